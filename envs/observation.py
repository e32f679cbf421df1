"""Layout of the per-agent observation vector (float32, 20 entries).

Each agent sees its own state, the other vehicle's state and relative
quantities. Distances "to conflict" are along the vehicle's own path to the
conflict point: positive before it, negative once past. An absent other
vehicle (it has left the map) reads ``OTHER_PRESENT = 0`` with its last state
frozen, distance :data:`FAR` and TTC at the cap. On the step a vehicle leaves
(it cleared the box, collided or timed out) it is still present, in the pose
that step put it in; it is absent from the next step on.

=====  ======================  ==========================================  ======
index  name                    meaning                                     unit
=====  ======================  ==========================================  ======
0      OWN_X                   own position x                              m
1      OWN_Y                   own position y                              m
2      OWN_VX                  own velocity x                              m/s
3      OWN_VY                  own velocity y                              m/s
4      OWN_SPEED               own speed                                   m/s
5      OWN_ACCEL               own acceleration of the last step           m/s^2
6      OWN_TO_CONFLICT         own path distance to the conflict point     m
7      OWN_TO_CLEAR            own distance until clear of the box         m
8      OTHER_X                 other position x                            m
9      OTHER_Y                 other position y                            m
10     OTHER_VX                other velocity x                            m/s
11     OTHER_VY                other velocity y                            m/s
12     OTHER_SPEED             other speed                                 m/s
13     OTHER_ACCEL             other acceleration of the last step         m/s^2
14     OTHER_TO_CONFLICT       other path distance to the conflict point   m
15     OTHER_PRESENT           1 while the other vehicle is on the map     -
16     DISTANCE                centre-to-centre distance                   m
17     TTC                     time to collision (eq8), capped             s
18     OWN_TIME_TO_CONFLICT    own time to the conflict point (-1: past)   s
19     OTHER_TIME_TO_CONFLICT  other time to the conflict point (-1: past) s
=====  ======================  ==========================================  ======
"""

import numpy as np

OWN_X, OWN_Y, OWN_VX, OWN_VY, OWN_SPEED, OWN_ACCEL, OWN_TO_CONFLICT, OWN_TO_CLEAR = range(8)
OTHER_X, OTHER_Y, OTHER_VX, OTHER_VY, OTHER_SPEED, OTHER_ACCEL, OTHER_TO_CONFLICT, OTHER_PRESENT = range(8, 16)
DISTANCE, TTC, OWN_TIME_TO_CONFLICT, OTHER_TIME_TO_CONFLICT = range(16, 20)
SIZE = 20
OWN_SIZE = 8
"""entries 0-7 describe the observing vehicle itself (the global state repeats them per vehicle)"""
NAMES = ("own_x", "own_y", "own_vx", "own_vy", "own_speed", "own_accel", "own_to_conflict", "own_to_clear",
         "other_x", "other_y", "other_vx", "other_vy", "other_speed", "other_accel", "other_to_conflict",
         "other_present", "distance", "ttc", "own_time_to_conflict", "other_time_to_conflict")
FAR = 1000.0
"""distance reported when the other vehicle is absent (m)"""


def make(**fields: float) -> np.ndarray:
    """An observation vector with the named fields set (lower-case names of the
    table above, e.g. ``own_speed=10.0``); the rest 0, except ``other_present``,
    which defaults to 1. For tests, benchmarks and hand-made situations."""
    o = np.zeros(SIZE, dtype=np.float32)
    o[OTHER_PRESENT] = 1.0
    for name, value in fields.items():
        if name not in NAMES:
            raise ValueError(f"unknown observation field {name!r} (known: {', '.join(NAMES)})")
        o[NAMES.index(name)] = value
    return o
