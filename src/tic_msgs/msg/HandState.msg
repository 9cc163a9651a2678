# Measured state of the hand as the hardware (or the simulator) reports it.
uint8 STATUS_OK=0
uint8 STATUS_STALE=1         # no data for longer than the configured timeout; commands are not forwarded
uint8 STATUS_DISCONNECTED=2  # serial port lost; the driver is reconnecting
uint8 STATUS_FAULT=3         # emergency stop sent; operator action needed
uint8 STATUS_CLOCK_FAULT=4   # the FSR board's clock disagrees with the host (rate, steps); commands still forwarded

std_msgs/Header header
float64[3] stroke            # [1] measured actuator position, thumb/index/middle, 0 = open, 1 = closed
float64[3] commanded_stroke  # [1] last command forwarded to the actuators
uint8 status
string message               # human-readable reason when status != STATUS_OK
