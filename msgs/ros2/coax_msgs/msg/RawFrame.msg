# One exposure of the RGB-NIR mosaic sensor, with the state it was taken under.
std_msgs/Header header      # stamp: mid-exposure; frame_id: the sensor's optical frame
uint64 sequence             # camera frame counter, +1 per exposure
uint8 subrange              # index of the sub-range (tunable-lens state) in the sensor config
float64 lens_power_dpt      # tunable-lens optical power during the exposure, diopters
bool lens_settled           # false if the lens was still moving during the exposure
uint16 pattern_id           # projected pattern, index into the projector config
uint8 pattern_shift         # phase-shift step of that pattern (0 = unshifted)
float32 exposure_us
string mosaic               # 2x2 layout of the mosaic, row-major, e.g. "RGBN"
uint8 bit_depth             # significant (low) bits in each 16-bit sample
sensor_msgs/Image image     # the raw mosaic, encoding "mono16", full sensor resolution
