"""The emulated rig's one twin world, moved by the emulators themselves.

`rig emulate` keeps the world's physical state (rig.twin.world) in a small
server (rig.twin.bus): the robot emulators' wheel speed changes move the
dish, the GRBL emulator's carriage sets the camera height, the tilt
firmware's fake servos tilt the platform. The emulated camera (rig.twin.camera,
`twin://` URLs) asks that server where everything is at the middle of each
exposure, lights the scene by the emulated LEDs on the fake hub's port power,
renders it with rig.sim's renderer in real time and writes the frame's truth
(docs/emulate.md, "Twin truth").
"""
