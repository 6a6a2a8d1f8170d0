# A flat matte target perpendicular to the optical axis. RawFrames logged after it, until the
# next CalibrationTarget, were taken with this target in place.
std_msgs/Header header
float64 distance_m          # from the stop along the optical axis
float32 reflectance         # nominal NIR reflectance 0..1, 0 = unknown
