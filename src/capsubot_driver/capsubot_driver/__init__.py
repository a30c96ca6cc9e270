"""Driver node: PWM command to the 1 ms voltage schedule of a programmable supply, over SCPI
(PyVISA) or to the simulator."""
