# Depth estimated from one sub-range (one tunable-lens state), before merging.
std_msgs/Header header           # stamp of the (last) raw frame used
uint8 subrange                   # sub-range index in the sensor config
float64 lens_power_dpt           # tunable-lens power of the frames used, diopters
uint64 first_sequence            # camera sequence of the first raw frame used
uint64 last_sequence             # camera sequence of the last raw frame used
float32 min_depth_m              # calibrated depth interval of this sub-range, metres
float32 max_depth_m
uint32 valid_pixels              # pixels with a depth value
uint32 signal_pixels             # pixels with pattern signal (valid or not)
sensor_msgs/Image depth          # 32FC1, metres along the optical axis, NaN = no depth
sensor_msgs/Image sigma          # 32FC1, one-sigma depth uncertainty, metres, NaN = no depth
