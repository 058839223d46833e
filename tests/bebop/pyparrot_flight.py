"""A third-party client flies the emulator: pyparrot 1.5.20 (PyPI), unmodified.

Run by tests/bebop_pyparrot.rs against an emulator on 127.0.0.1:44444
(pyparrot's fixed discovery port; it receives on UDP 43210). Connects,
takes off, flies forward for a second with PCMD, lands and disconnects.
Prints the flying states it saw; exits 0 only if it saw the drone take
off, fly and land.
"""
import sys

from pyparrot.Bebop import Bebop

bebop = Bebop(drone_type="Bebop2", ip_address="127.0.0.1")
if not bebop.connect(5):
    print("pyparrot: no connection", flush=True)
    sys.exit(2)
seen = []


def note():
    state = bebop.sensors.flying_state
    if not seen or seen[-1] != state:
        seen.append(state)


bebop.smart_sleep(1)
note()
bebop.safe_takeoff(15)
note()
bebop.fly_direct(roll=0, pitch=40, yaw=0, vertical_movement=0, duration=1)
note()
bebop.safe_land(15)
note()
battery = bebop.sensors.battery
bebop.disconnect()
print("pyparrot: states seen", seen, "battery", battery, flush=True)
ok = ("hovering" in seen or "flying" in seen) and seen[-1] == "landed"
sys.exit(0 if ok else 1)
