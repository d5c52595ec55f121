# A single string (agisim-replay publishes the gimbal's URDF on /robot_description).
string data
