# agisim-replay: angle between the sensor axis (from the IMU truth) and the direction it is
# commanded to: the line of sight to the target, or the held direction of a stabilised gimbal.
std_msgs/Header header

# Pointing error, rad.
float64 angle
