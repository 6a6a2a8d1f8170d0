# Request to the lens controller: go to a sub-range preset or to an explicit focal power.
std_msgs/Header header
uint8 subrange                  # sub-range index from the sensor config; 255 = use power_dpt
float64 power_dpt               # explicit focal power, diopters (used when subrange == 255)
