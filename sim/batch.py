"""Every body's state out of pymunk and every wrench in, once per step, with the fewest calls.

``pymunk.batch`` reads and writes all bodies in one C loop each; its Python wrappers around that
loop (a new cffi struct per call, field copies, the function address looked up again) and the
copy of the read buffer into numpy cost more than the loops themselves at 23 bodies. ``BodyBatch``
therefore builds each call's struct once and keeps one numpy view on pymunk's read buffer, and
calls ``cpSpaceEachBody`` and ``cpSpaceStep`` directly. Those are pymunk internals
(``pymunk._chipmunk_cffi``, ``Space._space``; pymunk is pinned in constraints.txt): at
construction the direct path is checked against the public ``pymunk.batch`` functions, and where
an internal is missing or differs the public path is used instead (``direct`` says which).
"""

from __future__ import annotations

import numpy as np
import pymunk
import pymunk.batch as pb

READ = (pb.BodyFields.ANGLE | pb.BodyFields.POSITION | pb.BodyFields.VELOCITY
        | pb.BodyFields.ANGULAR_VELOCITY)
WRITE = pb.BodyFields.FORCE | pb.BodyFields.TORQUE
READ_WIDTH = 6      # angle, x, y, vx, vy, ω per body
WRITE_WIDTH = 3     # fx, fy, torque per body


class BodyBatch:
    """``state`` (n_bodies, 6) = angle, x, y, vx, vy, ω of every body in pymunk's order (bodies
    as added, then the static body), valid after ``read()``; ``wrench`` (n_bodies, 3) = fx, fy,
    torque (field frame), applied by ``write()``; ``step(dt_s)`` steps the space. The set of
    bodies must not change."""

    def __init__(self, space: pymunk.Space) -> None:
        self.space = space
        self._read_buf = pb.Buffer()
        self._public_read()
        reference = np.frombuffer(self._read_buf.float_buf()).copy()
        self.n_bodies = reference.size // READ_WIDTH      # also the static body, last
        self.wrench = np.zeros((self.n_bodies, WRITE_WIDTH))
        self._write_buf = pb.Buffer()
        self._write_buf.set_float_buf(self.wrench)
        self.direct = False
        try:
            self._bind_direct()
            self._direct_read()
            self.direct = np.array_equal(self._view(), reference)
        except (AttributeError, ImportError, KeyError, TypeError):
            pass
        if not self.direct:
            self._public_read()
        # pymunk's read buffer has reached its size and is refilled in place from now on (it
        # grows only while filling past its capacity), so one view of it serves every step.
        self.state = self._view().reshape(self.n_bodies, READ_WIDTH)
        self.read = self._direct_read if self.direct else self._public_read
        self.read()
        if self._view().ctypes.data != self.state.ctypes.data:
            raise RuntimeError("pymunk.batch moved its read buffer while refilling it")
        self.write = self._direct_write if self.direct else self._public_write
        self.step = self._direct_step if self.direct else space.step

    def _view(self) -> np.ndarray:
        data = np.frombuffer(self._read_buf.float_buf())
        if data.size != self.n_bodies * READ_WIDTH:
            raise RuntimeError(f"pymunk.batch read {data.size} values for {self.n_bodies} bodies")
        return data

    def _bind_direct(self) -> None:
        from pymunk._chipmunk_cffi import ffi, lib

        self._lib = lib
        self._space_c = self.space._space
        self._get_fn = ffi.addressof(lib, "pmSpaceBodyGetIteratorFuncBatched")
        self._set_fn = ffi.addressof(lib, "pmSpaceBodySetIteratorFuncBatched")
        self._read_arr = self._read_buf._float_arr
        self._write_arr = self._write_buf._float_arr
        self._read_data = ffi.new("pmBatchedData *")
        self._read_data.fields = READ.value
        self._read_data.floatArray = self._read_arr
        self._read_data.intArray = self._read_buf._int_arr
        self._write_data = ffi.new("pmBatchedData *")
        self._write_data.fields = WRITE.value
        self._write_data.floatArray = self._write_arr
        self._write_data.intArray = self._write_buf._int_arr

    def _public_read(self) -> None:
        self._read_buf.clear()
        pb.get_space_bodies(self.space, READ, self._read_buf)

    def _public_write(self) -> None:
        pb.set_space_bodies(self.space, WRITE, self._write_buf)

    def _direct_read(self) -> None:
        self._read_arr.num = 0
        self._lib.cpSpaceEachBody(self._space_c, self._get_fn, self._read_data)

    def _direct_write(self) -> None:
        self._write_arr.num = 0          # the set iterator reads from the start
        self._lib.cpSpaceEachBody(self._space_c, self._set_fn, self._write_data)

    def _direct_step(self, dt_s: float) -> None:
        self._lib.cpSpaceStep(self._space_c, dt_s)
