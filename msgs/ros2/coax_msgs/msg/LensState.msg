# State of the electronically focus-tunable lens, published by lens_controller after every
# change and periodically while idle.
uint8 MODE_OFF = 0
uint8 MODE_FOCAL_POWER = 1      # closed-loop focal-power mode (the normal operating mode)
uint8 MODE_CURRENT = 2          # open-loop current mode

std_msgs/Header header          # stamp: when the state was read from the driver
uint8 subrange                  # sub-range index the lens is set for (255 = none / manual)
float64 commanded_power_dpt     # focal power last commanded, diopters
float64 power_dpt               # focal power reported by the driver, diopters
bool settled                    # true once the lens has reached the commanded power
float64 settle_time_s           # time from the command to settled, seconds (0 if not settled)
float32 temperature_c           # lens temperature reported by the driver, degrees Celsius
uint8 mode                      # one of MODE_*
string hardware_id              # driver serial number or "sim"
