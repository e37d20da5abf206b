"""UR controller emulator: speaks RTDE (30004), dashboard (29999) and script (30003) to the real ur-rtde
clients on 127.0.0.x, plus a JSON sim channel (30100) for tests and fault injection.

Run it as its own process (`python -m vservo.sim_backends.ur_emulator --host 127.0.0.2`, or
`EmulatorProcess`): the ur-rtde Python constructors hold the GIL while they connect.
"""
