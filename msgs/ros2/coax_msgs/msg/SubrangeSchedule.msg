# Which sub-ranges the sensor should visit, and how often, from the merger's coverage feedback.
std_msgs/Header header
uint8[] subranges                # sub-range indices to visit, in order, for one cycle
float32[] occupancy              # per sub-range index: fraction of pixels with valid depth there
float32[] signal_without_depth   # per sub-range index: fraction of pixels with signal but no depth
string reason                    # why this schedule ("all", "coverage", "forced by config")
