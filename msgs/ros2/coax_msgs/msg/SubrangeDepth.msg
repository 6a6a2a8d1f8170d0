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
uint8 shot_count                 # raw frames combined: 1 = single-shot, K = a K-step phase-shift set
uint32 image_width               # NIR grid the cells cover, pixels
uint32 image_height
uint16 cell_px                   # side of one output cell, NIR pixels: depth and sigma hold one
                                 # value per cell, ceil(image_width / cell_px) per row
sensor_msgs/Image depth          # 32FC1 per cell, metres along the optical axis, NaN = no depth
sensor_msgs/Image sigma          # 32FC1 per cell, one-sigma depth uncertainty, metres, NaN = no depth
