"""What a report page references (tests of the validate/allan report folders)."""

from __future__ import annotations

from html.parser import HTMLParser


class _Imgs(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.src: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        if tag == "img":
            self.src.append(str(dict(attrs)["src"]))


def image_sources(page: str) -> list[str]:
    """The ``src`` of every ``<img>`` in an HTML page, in order."""
    p = _Imgs()
    p.feed(page)
    return p.src
