"""Conventions shared by every stage of smallsize.

Units are SI inside the stack (m, s, rad, m/s, rad/s); millimetres and SSL integer units appear
only at protocol edges (SSL protobuf, radio packets). Names carry a unit suffix wherever the unit
could be doubted (``max_accel_mps2``).

Field frame: SSL-Vision's. Origin at the centre spot, +x along the field length, +y to the left of
+x, angles counter-clockwise from +x and wrapped to (-pi, pi].

Robot frame: +x forward (kicker side), +y left. Wheel i sits at angle alpha_i from +x at distance b
from the centre and rolls along (-sin alpha_i, cos alpha_i).

Time: ``t_ns`` is integer nanoseconds of ``time.monotonic_ns()`` or of the simulation clock; every
message says which instant its state is valid for.
"""
