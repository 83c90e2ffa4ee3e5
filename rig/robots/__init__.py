"""Mobile robots: interface in rig.devices, kinematics, coverage paths, and one
folder per robot (epuck2/, khepera4/) with codec, driver and emulator."""
