# Request to the lens controller: run the sub-range sequence, hold one sub-range, go to an
# explicit focal power, or stop the sequence where it is.
uint8 ACTION_RUN_SEQUENCE = 0   # cycle through the sub-ranges (the merger's schedule, else all)
uint8 ACTION_HOLD_SUBRANGE = 1  # go to the preset of `subrange` and stay there
uint8 ACTION_SET_POWER = 2      # go to `power_dpt` (manual) and stay there
uint8 ACTION_STOP = 3           # stop the sequence; the lens stays where it is

std_msgs/Header header
uint8 action                    # one of ACTION_*
uint8 subrange                  # sub-range index from the sensor config (ACTION_HOLD_SUBRANGE)
float64 power_dpt               # focal power, diopters (ACTION_SET_POWER)
