"""The gateway: serial links to the microcontrollers, NMEA GPS, IMU and camera (the executive level on the robot)."""
