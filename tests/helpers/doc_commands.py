"""Find the ``agisim-replay`` commands of the docs and run them as a reader would (tests/docs).

A doc command is a line of a fenced code block (no language, ``sh``, ``bash``, ``console``,
``shell``) that starts with ``agisim-replay`` — or has it after ``&&`` — joined with its ``\\``
continuation lines, tokenised like a POSIX shell (``# comments`` dropped). A line with a
placeholder word (``SOURCE``, ``TARGET``, ``LOG``) or an optional part (``[--imu PRESET]``) is a
synopsis, not a command; so is one with alternatives (``info|plot``) or an ellipsis. An HTML comment ``<!-- doc-test: KEY[=VALUE] ... -->`` before a block
applies to its commands: ``exit=N`` (expected exit status, default 0), ``skip=REASON``,
``full`` (run as written, not shortened).

The three tables below are everything the runner changes; extend them when a doc gains a
placeholder, a peer or a long command.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import shlex
import shutil
import socket
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

SHARED_LOGS = Path(__file__).resolve().parents[2].parent / "shared" / "logs"

#: placeholder token of the docs -> ("shared", log file in ../shared/logs) or ("make", maker name)
PLACEHOLDERS: dict[str, tuple[str, str]] = {
    "flight.bin": ("shared", "plane_sitl_ap443_soaring.bin"),
    "00000042.BIN": ("shared", "copter_real_ap344_crash.bin"),
    "sitl.bin": ("shared", "plane_sitl_ap443_soaring.bin"),
    "flight.tlog": ("shared", "quadplane_sitl_ap310.tlog"),
    "log.ulg": ("shared", "px4_sitl_quad_takeoff.ulg"),
    "flight.ulg": ("shared", "px4_sitl_quad_takeoff.ulg"),
    "~/jsbsim-models": ("make", "jsbsim_root"),  # a user JSBSim root holding scripts/my_flight.xml
    "sim.mcap.partial": ("make", "partial_mcap"),  # what a killed run leaves (docs/mcap.md)
}

#: substrings of a token that name hardware this machine has not -> what stands in for it
SUBSTITUTES: dict[str, str] = {
    "can:socketcan:can0": "can:virtual:doc-test",
}

#: run length the test uses when a doc command gives none or a longer one (s), per subcommand
#: ("" = main run), plus extra options: the same command on a shorter stretch of the same source
SHORTEN: dict[str, list[str]] = {
    "": ["--duration", "4"],
    "validate": ["--duration", "12", "--seeds", "2"],
    "allan": ["--duration", "60"],
}

_BLOCK_LANGS = {"", "sh", "bash", "console", "shell"}
_SYNOPSIS = re.compile(r"\[.*|.*\]|[A-Z][A-Z_]*(\.[a-zA-Z]+)?|.*(\.\.\.|…).*|[a-z]+(\|[a-z]+)+")
_PORT = re.compile(r"127\.0\.0\.1:(\d+)")


@dataclass
class DocCommand:
    """One command of a document: where it is, what it says, what it must do."""

    doc: str  # path relative to the repo root
    line: int
    text: str  # as written (continuations joined)
    argv: list[str]  # tokens after "agisim-replay"
    expect_exit: int = 0
    skip: str = ""
    full: bool = False

    @property
    def id(self) -> str:
        return f"{self.doc}:{self.line}"

    @property
    def subcommand(self) -> str:
        from agisim_replay.cli import SUBCOMMANDS

        return self.argv[0] if self.argv and self.argv[0] in SUBCOMMANDS else ""


def _marks(comment: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in shlex.split(comment):
        key, _, val = item.partition("=")
        out[key] = val
    return out


def commands_in(text: str, doc: str) -> list[DocCommand]:
    """The doc commands of one markdown text (see the module docstring)."""
    found: list[DocCommand] = []
    lines = text.splitlines()
    i = 0
    marks: dict[str, str] = {}
    while i < len(lines):
        m = re.match(r"\s*<!--\s*doc-test:(.*?)-->", lines[i])
        if m:
            marks = _marks(m.group(1))
            i += 1
            continue
        fence = re.match(r"\s*```\s*([A-Za-z]*)\s*$", lines[i])
        if not fence:
            if lines[i].strip():
                marks = {} if not lines[i].lstrip().startswith("<!--") else marks
            i += 1
            continue
        lang = fence.group(1).lower()
        j = i + 1
        while j < len(lines) and not re.match(r"\s*```\s*$", lines[j]):
            j += 1
        if lang in _BLOCK_LANGS:
            k = i + 1
            while k < j:
                start = k
                joined = lines[k].rstrip()
                while joined.endswith("\\") and k + 1 < j:
                    k += 1
                    joined = joined[:-1] + " " + lines[k].strip()
                k += 1
                cmd = _command(joined, doc, start + 1, marks)
                if cmd is not None:
                    found.append(cmd)
        marks = {}
        i = j + 1
    return found


def _command(line: str, doc: str, lineno: int, marks: dict[str, str]) -> DocCommand | None:
    body = line.strip()
    if body.startswith("$ "):
        body = body[2:]
    parts = [p.strip() for p in body.split("&&")]
    part = next((p for p in parts if p.startswith("agisim-replay ") or p == "agisim-replay"), None)
    if part is None:
        return None
    try:
        tokens = shlex.split(part, comments=True)
    except ValueError:
        return None
    argv = tokens[1:]
    if any(_SYNOPSIS.fullmatch(t) and t not in PLACEHOLDERS for t in argv):
        return None
    return DocCommand(doc, lineno, part.split(" #")[0].strip(), argv, int(marks.get("exit", "0") or 0),
                      marks.get("skip", ""), "full" in marks)


def find_commands(root: Path) -> list[DocCommand]:
    """Every doc command of README.md and docs/*.md, in document order."""
    out: list[DocCommand] = []
    for path in [root / "README.md", *sorted((root / "docs").glob("*.md"))]:
        out += commands_in(path.read_text(encoding="utf-8"), str(path.relative_to(root)))
    return out


# ------------------------------------------------------------------ running them
@dataclass
class Result:
    argv: list[str]
    exit_code: int | None = None
    stdout: str = ""
    stderr: str = ""
    skip: str = ""
    problems: list[str] = field(default_factory=list)


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def make_jsbsim_root(where: Path) -> Path:
    """A user JSBSim root as docs/jsbsim.md describes one: aircraft/c310 and scripts/my_flight.xml
    (the package's c3104 script), engine/ and systems/ left to the package's."""
    import jsbsim

    pkg = Path(jsbsim.get_default_root_dir())
    root = where / "jsbsim-models"
    if not root.exists():
        shutil.copytree(pkg / "aircraft" / "c310", root / "aircraft" / "c310")
        (root / "scripts").mkdir()
        shutil.copy(pkg / "scripts" / "c3104.xml", root / "scripts" / "my_flight.xml")
    return root


def make_partial_mcap(where: Path) -> Path:
    """``sim.mcap.partial`` as a run killed part-way leaves it: a real run's MCAP cut off in the
    middle of a chunk (no summary, no footer, the last chunk incomplete)."""
    from agisim_replay.cli import main

    partial = where / "killed-run" / "sim.mcap.partial"  # its own folder: recover writes sim.mcap beside it
    if not partial.exists():
        partial.parent.mkdir()
        whole = partial.parent / "whole-run.mcap"
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            rc = main(["synthetic:turn?duration=6", "--out", str(whole), "--quiet",
                       "--sink-opt", "mcap.chunk_bytes=65536"])
        if rc != 0:
            raise RuntimeError(f"making {partial.name}: the run exited {rc}")
        data = whole.read_bytes()
        partial.write_bytes(data[: int(len(data) * 0.7)])
        whole.unlink()
    return partial


MAKERS: dict[str, Callable[[Path], Path]] = {"jsbsim_root": make_jsbsim_root, "partial_mcap": make_partial_mcap}


@contextlib.contextmanager
def _ardupilot_peer(port: int) -> Iterator[None]:
    """tests/peers' ArduPilot SITL, sending servo frames to the bridge until the run ends."""
    from peers.ardupilot_sitl import ArduPilotSitlPeer

    stop = threading.Event()
    peer = ArduPilotSitlPeer(("127.0.0.1", port))

    def play() -> None:
        while not stop.is_set():
            peer.step(timeout=0.2)

    th = threading.Thread(target=play, daemon=True)
    th.start()
    try:
        yield
    finally:
        stop.set()
        th.join(5)
        peer.close()


@contextlib.contextmanager
def _px4_peer(port: int) -> Iterator[None]:
    """tests/peers' PX4 SITL: connects to the bridge and answers every HIL_SENSOR."""
    from peers.px4_sitl import Px4SitlPeer

    peer = Px4SitlPeer(("127.0.0.1", port))

    def play() -> None:
        try:
            peer.connect(timeout=30.0)
            peer.run(10**7, timeout=120.0, idle_s=5.0)
        except OSError:
            pass

    th = threading.Thread(target=play, daemon=True)
    th.start()
    try:
        yield
    finally:
        th.join(10)
        peer.close()


#: output scheme -> the peer that plays the other side (started before the command runs)
PEERS: dict[str, Callable[[int], Any]] = {
    "sitl+ardupilot:": _ardupilot_peer,
    "sitl+px4:": _px4_peer,
}


class DocRunner:
    """Runs one document's commands in order in one working folder (memoised: a command runs
    the earlier ones first, since a later example may read what an earlier one wrote)."""

    def __init__(self, root: Path, workdir: Path, commands: list[DocCommand]) -> None:
        self.root = root
        self.workdir = workdir
        self.commands = commands
        self.done: dict[str, Result] = {}

    def run(self, cmd: DocCommand) -> Result:
        for earlier in self.commands[: self.commands.index(cmd)]:
            if earlier.id not in self.done:
                self.done[earlier.id] = self._run(earlier)
        if cmd.id not in self.done:
            self.done[cmd.id] = self._run(cmd)
        return self.done[cmd.id]

    # -------------------------------------------------------------- argv rewriting
    def _argv(self, cmd: DocCommand) -> tuple[list[str], str, list[tuple[str, int]]]:
        argv: list[str] = []
        peers: list[tuple[str, int]] = []
        for tok in cmd.argv:
            if tok in PLACEHOLDERS:
                kind, name = PLACEHOLDERS[tok]
                if kind == "shared":
                    path = SHARED_LOGS / name
                    if not path.is_file():
                        return [], f"needs ../shared/logs/{name} (stands for {tok})", []
                    tok = str(path)
                else:
                    tok = str(MAKERS[name](self.workdir))
            for old, new in SUBSTITUTES.items():
                tok = tok.replace(old, new)
            if (self.root / tok.split("?")[0]).exists() and "/" in tok and not tok.startswith("/"):
                tok = str(self.root / tok)  # a repo file (samples/...)
            elif ":" in tok and "/" in tok and not tok.startswith("/"):
                scheme, _, rest = tok.partition(":")  # a repo file behind a spec: motion:samples/..., psd:samples/...
                if scheme.isalpha() and rest and not rest.startswith("/") and (self.root / rest.split("?")[0]).is_file():
                    tok = f"{scheme}:{self.root / rest}"
            m = _PORT.search(tok)
            if m:
                scheme = tok.split("//")[0]
                kind = socket.SOCK_DGRAM if scheme.startswith(("sitl+ardupilot", "mavlink+udp")) else socket.SOCK_STREAM
                port = _free_port(kind)
                tok = _PORT.sub(f"127.0.0.1:{port}", tok)
                if scheme in PEERS:
                    peers.append((scheme, port))
            argv.append(tok)
        sub = cmd.subcommand
        if not cmd.full and sub in SHORTEN and "--duration" in argv:  # cut a longer stated run
            i = argv.index("--duration") + 1
            argv[i] = str(min(float(argv[i]), float(SHORTEN[sub][1])))
        if not cmd.full and sub in SHORTEN and "--duration" not in argv:
            extra = list(SHORTEN[sub])
            if "--seeds" in argv and "--seeds" in extra:
                i = extra.index("--seeds")
                del extra[i:i + 2]
            argv += extra
        argv += self._overwrite(argv, sub)
        return argv, "", peers

    def _overwrite(self, argv: list[str], sub: str) -> list[str]:
        """``--overwrite`` when an earlier example of the document already wrote an output."""
        outs = [argv[i + 1] for i, t in enumerate(argv[:-1]) if t in ("--out", "-o", "--report", "--plot")]
        exists = [o for o in outs if "://" not in o and ":" not in o.split("/")[0] and (self.workdir / o).exists()]
        if not exists or "--overwrite" in argv:
            return []
        if sub == "compare":  # compare refuses an existing --plot and has no --overwrite
            for o in exists:
                (self.workdir / o).unlink()
            return []
        return ["--overwrite"]

    # -------------------------------------------------------------- running
    def _run(self, cmd: DocCommand) -> Result:
        if cmd.skip:
            return Result(cmd.argv, skip=cmd.skip)
        argv, skip, peers = self._argv(cmd)
        if skip:
            return Result(cmd.argv, skip=skip)
        from agisim_replay.cli import main

        res = Result(argv)
        out, err = io.StringIO(), io.StringIO()
        old = os.getcwd()
        os.chdir(self.workdir)
        try:
            with contextlib.ExitStack() as stack:
                for scheme, port in peers:
                    stack.enter_context(PEERS[scheme](port))
                with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                    try:
                        res.exit_code = main(list(argv))
                    except SystemExit as exc:  # --version, --help
                        res.exit_code = int(exc.code or 0)
        finally:
            os.chdir(old)
        res.stdout, res.stderr = out.getvalue(), err.getvalue()
        if res.exit_code == 0:
            res.problems = self._check_outputs(argv)
        return res

    def _check_outputs(self, argv: list[str]) -> list[str]:
        """Every file the command names as output exists and is not empty."""
        problems = []
        for i, tok in enumerate(argv[:-1]):
            if tok not in ("--out", "-o", "--report", "--plot"):
                continue
            target = argv[i + 1]
            if ":" in target.split("/")[0] or "://" in target:
                continue  # a live output (URL scheme)
            path = self.workdir / target.split("?")[0]
            if tok == "--report":
                if not (path / "index.html").is_file():
                    problems.append(f"report {target}/index.html was not written")
            elif not path.is_file() or path.stat().st_size == 0:
                problems.append(f"output {target} was not written")
        return problems
