# The pattern the projector is showing, published by pattern_projector on every change.
uint16 PATTERN_DARK = 65535      # projector dark: ambient/albedo-only frames

std_msgs/Header header           # stamp: when the pattern became visible
uint16 pattern_id                # index into the projector config, or PATTERN_DARK
uint8 pattern_shift              # phase-shift step (0 = unshifted)
uint8 shift_count                # number of phase-shift steps of this pattern (1 = single shot)
float32 period_o_px              # grating period along the ordinary-meridian direction, as the sensor
                                 # sees it (co-axial: the same at every depth), NIR pixels
float32 period_e_px              # grating period along the extraordinary-meridian direction, NIR pixels
float32 exposure_us              # illumination time per frame, microseconds
string name                      # pattern name from the config, e.g. "crossed_sine_near"
