"""Vectorised decoding/encoding of RPLIDAR measurement nodes into the SDK's HQ node format.

Output of every decoder is a ``Nodes`` batch of the SDK's ``sl_lidar_response_measurement_node_hq_t``
fields (what ``schemas.Scan`` carries):

- ``angle_z_q14`` u2: device angle, degrees clockwise from the lidar front, x 16384 / 90
- ``dist_mm_q2``  u4: distance [mm] x 4, 0 = no return
- ``quality``     u1: the SDK's HQ quality (standard: the node's 6-bit quality << 2; express: 188
                      for a return, as the SDK sets for capsules)
- ``flag``        u1: bit 0 = first sample of a revolution

Standard node (5 bytes, SCAN 0x20): ``byte0 = quality[7:2] | !S[1] | S[0]``,
``u16 (byte1, byte2) = angle_q6[15:1] | check[0]`` (check bit always 1), ``u16 (byte3, byte4) =
distance_q2``. Valid when ``S != !S``, ``check == 1`` and the angle is below 360 deg.

Legacy express capsule (84 bytes, EXPRESS_SCAN 0x82 mode 0): ``byte0 = 0xA<<4 | checksum[3:0]``,
``byte1 = 0x5<<4 | checksum[7:4]`` (checksum = XOR of bytes 2..83), ``u16 start_angle_q6[14:0] |
S[15]``, then 16 cabins of 5 bytes ``u16 d1, u16 d2, u8 offsets``: ``distance_mm = d >> 2``,
angle offset ``dtheta_q3 = (offsets nibble) | (d & 3) << 4`` (6 bits, q3 degrees, subtracted).
The 32 sample angles of capsule i are interpolated between its start angle and the start angle
of capsule i+1 (wrapping at 360 deg): ``theta_k = w_i + k * diff(w_i, w_i+1) / 32 - dtheta_k``,
with the SDK's integer arithmetic (q8 start angles, q16 accumulator). A capsule is therefore
decoded only when the next one has arrived.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .protocol import EXPRESS_CAPSULE_LEN, STANDARD_NODE_LEN

ANGLE_360_Q6 = 360 << 6
ANGLE_360_Q8 = 360 << 8
ANGLE_360_Q16 = 360 << 16
EXPRESS_QUALITY = 0x2F << 2
"""Quality the SDK assigns to an express sample with a return."""
SAMPLES_PER_CAPSULE = 32
GAP_TOLERANCE = 0.15
"""Express: a capsule's angle step may differ from the previous one by this share (motor jitter);
more means its successor was lost and its samples are dropped."""
MAX_DIST_MM = 16383
"""Largest distance a node can carry [mm] (14-bit express field)."""


@dataclass(frozen=True)
class Nodes:
    """A batch of HQ nodes (arrays of equal length N)."""

    angle_z_q14: np.ndarray  # u2[N]
    dist_mm_q2: np.ndarray  # u4[N]
    quality: np.ndarray  # u1[N]
    flag: np.ndarray  # u1[N]

    def __len__(self) -> int:
        return int(self.angle_z_q14.shape[0])

    @staticmethod
    def empty() -> "Nodes":
        return Nodes(np.zeros(0, np.uint16), np.zeros(0, np.uint32), np.zeros(0, np.uint8), np.zeros(0, np.uint8))

    @staticmethod
    def concat(parts: list["Nodes"]) -> "Nodes":
        parts = [p for p in parts if len(p)]
        if not parts:
            return Nodes.empty()
        if len(parts) == 1:
            return parts[0]
        return Nodes(*(np.concatenate([getattr(p, f) for p in parts]) for f in _FIELDS))

    def slice(self, start: int, stop: int | None = None) -> "Nodes":
        return Nodes(*(getattr(self, f)[start:stop] for f in _FIELDS))

    def angles_deg(self) -> np.ndarray:
        """Device angles [deg, clockwise]."""
        return self.angle_z_q14.astype(np.float64) * (90.0 / 16384.0)

    def dist_mm(self) -> np.ndarray:
        """Distances [mm], 0 = no return."""
        return self.dist_mm_q2.astype(np.float64) / 4.0


_FIELDS = ("angle_z_q14", "dist_mm_q2", "quality", "flag")


def _q6_to_q14(angle_q6: np.ndarray) -> np.ndarray:
    return ((angle_q6.astype(np.int64) << 8) // 90).astype(np.uint16)


# ---------------------------------------------------------------- standard nodes

def standard_valid(raw: np.ndarray) -> np.ndarray:
    """Validity of 5-byte nodes ``raw`` u1[N, 5] (start/inverse flags, check bit, angle < 360)."""
    b0 = raw[:, 0]
    angle_q6 = (raw[:, 1].astype(np.uint32) >> 1) | (raw[:, 2].astype(np.uint32) << 7)
    return ((b0 & 1) != ((b0 >> 1) & 1)) & ((raw[:, 1] & 1) == 1) & (angle_q6 < ANGLE_360_Q6)


def decode_standard(raw: np.ndarray) -> Nodes:
    """Decode 5-byte nodes ``raw`` u1[N, 5] (assumed valid, see ``standard_valid``) to HQ nodes."""
    raw = np.asarray(raw, dtype=np.uint8).reshape(-1, STANDARD_NODE_LEN)
    angle_q6 = (raw[:, 1].astype(np.uint32) >> 1) | (raw[:, 2].astype(np.uint32) << 7)
    dist_q2 = raw[:, 3].astype(np.uint32) | (raw[:, 4].astype(np.uint32) << 8)
    return Nodes(_q6_to_q14(angle_q6), dist_q2, (raw[:, 0] & 0xFC).astype(np.uint8), (raw[:, 0] & 1).astype(np.uint8))


def encode_standard(angle_deg: np.ndarray, dist_mm: np.ndarray, quality6: np.ndarray, start: np.ndarray) -> bytes:
    """Encode samples as 5-byte nodes.

    ``angle_deg`` device angles [deg clockwise, any range, wrapped to [0, 360)], ``dist_mm`` [mm]
    (0 = no return; clipped to the 16-bit q2 range), ``quality6`` 0..63, ``start`` bool (S flag).
    """
    angle_q6 = np.round(np.mod(np.asarray(angle_deg, np.float64), 360.0) * 64.0).astype(np.int64) % ANGLE_360_Q6
    dist_q2 = np.clip(np.round(np.asarray(dist_mm, np.float64) * 4.0), 0, 0xFFFF).astype(np.uint32)
    s = np.asarray(start, bool).astype(np.uint8)
    q = np.clip(np.asarray(quality6), 0, 63).astype(np.uint8)
    out = np.empty((angle_q6.shape[0], STANDARD_NODE_LEN), np.uint8)
    out[:, 0] = (q << 2) | ((1 - s) << 1) | s
    word = (angle_q6 << 1) | 1
    out[:, 1] = word & 0xFF
    out[:, 2] = word >> 8
    out[:, 3] = dist_q2 & 0xFF
    out[:, 4] = dist_q2 >> 8
    return out.tobytes()


# ---------------------------------------------------------------- express capsules

def capsule_checksum(raw: np.ndarray) -> np.ndarray:
    """XOR of bytes 2..83 of each capsule ``raw`` u1[M, 84]."""
    return np.bitwise_xor.reduce(raw[:, 2:], axis=1).astype(np.uint8)


def capsule_valid(raw: np.ndarray) -> np.ndarray:
    """Sync nibbles (0xA, 0x5) and checksum of each capsule ``raw`` u1[M, 84]."""
    stored = (raw[:, 0] & 0x0F) | ((raw[:, 1] & 0x0F) << 4)
    return ((raw[:, 0] >> 4) == 0xA) & ((raw[:, 1] >> 4) == 0x5) & (capsule_checksum(raw) == stored)


def capsule_start_q6(raw: np.ndarray) -> np.ndarray:
    """Start angle [deg q6] of each capsule (start flag masked off), int64[M]."""
    return (raw[:, 2].astype(np.int64) | (raw[:, 3].astype(np.int64) << 8)) & 0x7FFF


class ExpressDecoder:
    """Stateful decoder of consecutive legacy express capsules into HQ nodes.

    ``push(capsules)`` returns the nodes of every capsule whose successor is known; the last
    capsule waits for the next call. ``flush()`` decodes a waiting capsule with the last angle
    step (used when the stream breaks). Revolution starts (flag bit 0) are where the
    compensated, unwrapped angle crosses a multiple of 360 deg.
    """

    def __init__(self) -> None:
        self._pending: np.ndarray | None = None  # u1[84]
        self._last_diff_q8: int | None = None
        self._rev = None  # revolution index (floor of unwrapped angle / 360) of the last sample
        self._base_q16 = 0  # unwrapped start angle of the pending capsule [q16]
        self.dropped_samples = 0  # samples of capsules whose successor was missing (not published)

    def reset(self) -> None:
        self.__init__()

    def push(self, capsules: np.ndarray) -> Nodes:
        caps = np.asarray(capsules, np.uint8).reshape(-1, EXPRESS_CAPSULE_LEN)
        if caps.shape[0] == 0:
            return Nodes.empty()
        if self._pending is not None:
            caps = np.concatenate([self._pending[None, :], caps])
        self._pending = caps[-1].copy()
        if caps.shape[0] < 2:
            return Nodes.empty()
        start_q8 = capsule_start_q6(caps) << 2
        diff = np.diff(start_q8)
        diff = np.where(diff < 0, diff + ANGLE_360_Q8, diff)
        # A step unlike the usual one means the capsule after this one was lost or truncated (or
        # the start angle is corrupt): its samples cannot be placed, so they are dropped.
        ref = self._last_diff_q8 if self._last_diff_q8 is not None else int(np.median(diff))
        tol = max(int(ref * GAP_TOLERANCE), 64)
        bad = np.abs(diff - ref) > tol
        keep = np.repeat(~bad, SAMPLES_PER_CAPSULE)
        nodes = self._decode(caps[:-1], start_q8[:-1], diff, keep)  # true steps keep the unwrapping right
        self.dropped_samples += int(bad.sum()) * SAMPLES_PER_CAPSULE
        good = diff[~bad]
        self._last_diff_q8 = int(good[-1]) if good.size else ref
        return nodes

    def flush(self) -> Nodes:
        """Decode the waiting capsule with the last known angle step; forget it."""
        if self._pending is None:
            return Nodes.empty()
        caps = self._pending[None, :]
        self._pending = None
        if self._last_diff_q8 is None:
            return Nodes.empty()
        start_q8 = capsule_start_q6(caps) << 2
        return self._decode(caps, start_q8, np.array([self._last_diff_q8], np.int64))

    def _decode(self, caps: np.ndarray, start_q8: np.ndarray, diff_q8: np.ndarray,
                keep: np.ndarray | None = None) -> Nodes:
        """Samples of ``caps`` (start angles q8, steps to their successors q8); ``keep`` bool[32 m]
        selects the samples returned (the revolution flags are computed over all of them)."""
        m = caps.shape[0]
        cab = caps[:, 4:].reshape(m, 16, 5).astype(np.int64)
        d1 = cab[:, :, 0] | (cab[:, :, 1] << 8)
        d2 = cab[:, :, 2] | (cab[:, :, 3] << 8)
        off = cab[:, :, 4]
        dist_q2 = np.stack([d1 & 0xFFFC, d2 & 0xFFFC], axis=2).reshape(m, 32)
        off_q3 = np.stack([(off & 0xF) | ((d1 & 3) << 4), (off >> 4) | ((d2 & 3) << 4)], axis=2).reshape(m, 32)
        inc_q16 = diff_q8 << 3
        k = np.arange(SAMPLES_PER_CAPSULE, dtype=np.int64)
        raw_q16 = (start_q8 << 8)[:, None] + k[None, :] * inc_q16[:, None]
        comp_q16 = raw_q16 - (off_q3 << 13)
        angle_q6 = (comp_q16 >> 10) % ANGLE_360_Q6
        # unwrapped compensated angle -> revolution index -> start flags
        start0 = int(start_q8[0]) << 8
        if self._rev is None:
            u0 = start0
        else:  # the congruent angle at or just after the expected one (exact unless capsules were lost)
            quarter = ANGLE_360_Q16 // 4
            u0 = start0 + ANGLE_360_Q16 * -((start0 - self._base_q16 + quarter) // ANGLE_360_Q16)
        caps_base = u0 + np.concatenate([[0], np.cumsum(diff_q8[:-1])]) * 256
        unwrapped = caps_base[:, None] + k[None, :] * inc_q16[:, None] - (off_q3 << 13)
        rev = np.floor_divide(unwrapped.reshape(-1), ANGLE_360_Q16)
        prev = int(rev[0]) if self._rev is None else self._rev
        run = np.maximum.accumulate(np.maximum(rev, prev))
        self._rev = int(run[-1])
        d = dist_q2.reshape(-1).astype(np.uint32)
        angle_q6 = angle_q6.reshape(-1)
        if keep is not None and not keep.all():  # a revolution start inside dropped samples moves
            run, d, angle_q6 = run[keep], d[keep], angle_q6[keep]  # to the next kept sample
        before = np.concatenate([[prev], run[:-1]])
        flag = (run > before).astype(np.uint8)
        self._base_q16 = int(caps_base[-1] + diff_q8[-1] * 256)
        if self._rev > 1000:  # keep the unwrapped numbers small: rebase by whole revolutions
            self._base_q16 -= self._rev * ANGLE_360_Q16
            self._rev = 0
        quality = np.where(d > 0, EXPRESS_QUALITY, 0).astype(np.uint8)
        return Nodes(_q6_to_q14(angle_q6), d, quality, flag)


def encode_capsules(angle_deg: np.ndarray, dist_mm: np.ndarray, next_start_deg: float | None = None,
                    first: bool = False) -> tuple[bytes, float]:
    """Encode 32*M samples as M legacy express capsules.

    ``angle_deg``: unwrapped, increasing device angles [deg clockwise] of the samples, in order;
    ``dist_mm`` [mm] (0 = no return, clipped to 16383). Each capsule's start angle is its first
    sample's angle plus 0.25 deg; the per-sample offset (0..31 q3, i.e. 0..3.875 deg) makes the
    decoded angle match the sample to 1/8 deg. The last capsule's angle step needs the start
    angle of the capsule after it: ``next_start_deg`` (unwrapped), or the last step is reused.
    ``first`` sets the S flag of the first capsule (the first after EXPRESS_SCAN).
    Returns ``(bytes, start_deg_of_next_capsule)``.
    """
    a = np.asarray(angle_deg, np.float64)
    n = a.shape[0]
    if n % SAMPLES_PER_CAPSULE:
        raise ValueError(f"express encoding needs a multiple of 32 samples, got {n}")
    m = n // SAMPLES_PER_CAPSULE
    if m == 0:
        return b"", float(next_start_deg or 0.0)
    a = a.reshape(m, SAMPLES_PER_CAPSULE)
    start_q6 = np.floor(a[:, 0] * 64.0).astype(np.int64) + 16  # unwrapped, biased +0.25 deg
    if next_start_deg is None:
        step = (a[-1, -1] - a[-1, 0]) * 32.0 / 31.0 if SAMPLES_PER_CAPSULE > 1 else 0.0
        nxt = a[-1, 0] + step
    else:
        nxt = float(next_start_deg)
    nxt_q6 = int(np.floor(nxt * 64.0)) + 16
    starts_all = np.concatenate([start_q6, [nxt_q6]])
    diff_q8 = np.diff(starts_all) << 2
    start_q8 = (start_q6 % ANGLE_360_Q6) << 2
    k = np.arange(SAMPLES_PER_CAPSULE, dtype=np.int64)
    raw_q16 = (start_q6 << 10)[:, None] + k[None, :] * (diff_q8 << 3)[:, None]  # unwrapped
    want_q16 = a * 65536.0
    off_q3 = np.clip(np.round((raw_q16 - want_q16) / 8192.0), 0, 31).astype(np.int64)
    dist = np.clip(np.round(np.asarray(dist_mm, np.float64)), 0, MAX_DIST_MM).astype(np.int64).reshape(m, 32)
    dword = (dist << 2) | (off_q3 >> 4)
    out = np.zeros((m, EXPRESS_CAPSULE_LEN), np.uint8)
    sw = start_q8 >> 2
    if first:
        sw = sw.copy()
        sw[0] |= 0x8000
    out[:, 2] = sw & 0xFF
    out[:, 3] = sw >> 8
    cab = np.zeros((m, 16, 5), np.uint8)
    cab[:, :, 0] = dword[:, 0::2] & 0xFF
    cab[:, :, 1] = dword[:, 0::2] >> 8
    cab[:, :, 2] = dword[:, 1::2] & 0xFF
    cab[:, :, 3] = dword[:, 1::2] >> 8
    cab[:, :, 4] = (off_q3[:, 0::2] & 0xF) | ((off_q3[:, 1::2] & 0xF) << 4)
    out[:, 4:] = cab.reshape(m, 80)
    cs = capsule_checksum(out)
    out[:, 0] = 0xA0 | (cs & 0x0F)
    out[:, 1] = 0x50 | (cs >> 4)
    return out.tobytes(), nxt
