# The state of the robot as a whole, published on /robot/state.
bool ready          # enabled and able to operate
bool enabled        # the motors are enabled
bool stopped        # an emergency stop is asserted
bool error          # some component reports an error

# The physical e-stop button.
uint8 estop_button
uint8 ESTOP_BUTTON_UNPRESSED = 0   # not pressed, robot not stopped by it
uint8 ESTOP_BUTTON_PRESSED = 1
uint8 ESTOP_BUTTON_UNKNOWN = 2     # the stop came from a source other than the button
uint8 ESTOP_BUTTON_RELEASED = 3    # released, but the robot is still stopped

# What asserted the stop, when `stopped` is true.
uint8 estop_source
uint8 ESTOP_SOURCE_NONE = 0
uint8 ESTOP_SOURCE_USER = 1        # the button
uint8 ESTOP_SOURCE_UNKNOWN = 2
uint8 ESTOP_SOURCE_FAULT = 3       # a motor controller, after a joint fault
uint8 ESTOP_SOURCE_BRAIN = 4       # a motor controller, after losing the main computer's heartbeat
