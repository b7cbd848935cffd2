"""Resynchronising decoders for the RPLIDAR byte stream, and revolution assembly.

``ScanStreamDecoder`` turns the bytes that follow a SCAN / EXPRESS_SCAN request into HQ
``Nodes``: it skips the response descriptor, decodes packets in bulk (numpy), and when a packet
fails validation (garbage, a truncated packet, a boot banner) it searches for the next offset
where valid packets start again, counting every discarded byte in ``bad_bytes``. It never
raises on input bytes.

Validation: standard nodes carry only 3 check bits (S/!S and the check bit), so a node must also
have an angle below 360 deg and be within ``max_jump_deg`` of the previous node; after a loss of
sync ``resync_nodes`` consecutive such nodes are required. Express capsules carry sync nibbles and
an 8-bit checksum; after a loss of sync a capsule confirmed by a valid successor is preferred.

``ResponseReader`` extracts single replies (GET_INFO, ...) after skipping anything that is not
the expected descriptor. Per standard-mode revolution, ``drop_intruders`` removes samples that do
not fit the angle grid and ``drop_unexplained`` (the scene check) returns that neither their
neighbours nor the previous revolution vouch for. ``RevolutionAssembler`` cuts the node stream at start flags into
revolutions with a stamp (time of the first sample) and measured duration.
"""

from __future__ import annotations

from bisect import bisect_left
from dataclasses import dataclass

import numpy as np

from . import nodes as nd
from .nodes import ExpressDecoder, Nodes
from .protocol import (DESCRIPTOR_LEN, EXPRESS_CAPSULE_LEN, EXPRESS_DESCRIPTOR, SCAN_DESCRIPTOR, STANDARD_NODE_LEN,
                       Descriptor)

SCAN_MODES = ("express", "standard")
SEARCH_WINDOW = 128
"""Bytes searched per resynchronisation step (bounds the work per step; the search then moves on)."""
COPY_LIMIT = SEARCH_WINDOW + 4 * EXPRESS_CAPSULE_LEN


@dataclass(frozen=True)
class StreamOptions:
    """Resynchronisation tuning."""

    max_jump_deg: float = 4.0  # standard: largest angle step between consecutive nodes [deg]
    resync_nodes: int = 3  # standard: consecutive plausible nodes needed to regain sync
    near_jump_deg: float = 3.0  # standard: a single node this close after the last one resyncs
    max_buffer_bytes: int = 1 << 16  # bytes kept while waiting for a decision


def _angle_q6(raw: np.ndarray) -> np.ndarray:
    return ((raw[:, 1].astype(np.int64) >> 1) | (raw[:, 2].astype(np.int64) << 7))


BACK_TOLERANCE_Q6 = 64
"""Standard nodes may step back by up to 1 deg (angle jitter) and still count as continuous."""


def _step_ok(a: np.ndarray, b: np.ndarray, max_jump_q6: int) -> np.ndarray:
    """Node angle ``b`` continues ``a`` (q6): a forward step <= max_jump, or a tiny step back."""
    d = np.mod(b - a, nd.ANGLE_360_Q6)
    return (d <= max_jump_q6) | (d >= nd.ANGLE_360_Q6 - BACK_TOLERANCE_Q6)


HOLD_SLACK = 64
"""Standard: bytes of garbage after a held node searched for its continuation before it is accepted."""
START_WINDOW_Q6 = 10 * 64
"""A standard node flagged as a revolution start must be at a wrap or within 10 deg of 0 deg."""


def _start_plausible(raw: np.ndarray, q6: np.ndarray, prev_q6: np.ndarray | None) -> np.ndarray:
    """False for nodes whose start flag is set away from the 0 deg crossing (garbage).

    With a previous node the step must wrap through 0 deg; without one the angle must lie
    within 10 deg of 0 deg.
    """
    s = (raw[:, 0] & 1) == 1
    if prev_q6 is None:
        return ~s | (q6 < START_WINDOW_Q6) | (q6 > nd.ANGLE_360_Q6 - START_WINDOW_Q6)
    return ~s | (prev_q6 - q6 > nd.ANGLE_360_Q6 // 2)


def _step_ok_int(a: int, b: int, max_jump_q6: int) -> bool:
    """``_step_ok`` for one pair of angles (q6)."""
    d = (b - a) % nd.ANGLE_360_Q6
    return d <= max_jump_q6 or d >= nd.ANGLE_360_Q6 - BACK_TOLERANCE_Q6


class _OffsetTable:
    """Standard-node fields at every byte offset of a buffer, for resynchronisation.

    ``v`` / ``q6`` / ``s``: the node starting at offset o is valid / its angle / its start flag;
    ``link[o]``: the node at o+5 validly continues the one at o; ``start[o]``: a node that may begin
    a chain (valid, start flag only near 0 deg); ``chain[o]``: ``start[o]`` and the ``resync_nodes``
    nodes from o linked. ``_breaks[r]``: sorted j with ``link[r + 5j]`` false (per residue mod 5).
    """

    def __init__(self, a: np.ndarray, max_jump_q6: int, resync_nodes: int) -> None:
        L = STANDARD_NODE_LEN
        self.size = a.shape[0]
        total = max(self.size - (L - 1), 0)
        b = a.astype(np.int64)
        b0, b1, b2 = b[:total], b[1:total + 1], b[2:total + 2]
        self.q6 = q6 = (b1 >> 1) | (b2 << 7)
        self.s = s = (b0 & 1) == 1
        self.v = v = (s != (((b0 >> 1) & 1) == 1)) & ((b1 & 1) == 1) & (q6 < nd.ANGLE_360_Q6)
        here, nxt = q6[:max(total - L, 0)], q6[L:]
        self.link = v[L:] & _step_ok(here, nxt, max_jump_q6) & (~s[L:] | (here - nxt > nd.ANGLE_360_Q6 // 2))
        near_zero = (q6 < START_WINDOW_Q6) | (q6 > nd.ANGLE_360_Q6 - START_WINDOW_Q6)
        self.start = v & (~s | near_zero)
        m = max(total - L * (resync_nodes - 1), 0)
        self.chain = self.start[:m].copy()
        for j in range(resync_nodes - 1):
            self.chain &= self.link[L * j:L * j + m]
        broken = ~self.link
        self._breaks = [np.flatnonzero(broken[r::L]).tolist() for r in range(L)]

    def chain_good(self, pos: int, n: int, last_q6: int | None, max_jump_q6: int) -> int:
        """Leading nodes of the ``n`` at ``pos``, ``pos + 5``, ... that are valid and continuous."""
        q6 = int(self.q6[pos])
        if last_q6 is None:
            if not self.start[pos]:
                return 0
        elif not (self.v[pos] and _step_ok_int(last_q6, q6, max_jump_q6)
                  and (not self.s[pos] or last_q6 - q6 > nd.ANGLE_360_Q6 // 2)):
            return 0
        r, j0 = pos % STANDARD_NODE_LEN, pos // STANDARD_NODE_LEN
        breaks = self._breaks[r]
        i = bisect_left(breaks, j0)
        return n if i == len(breaks) else min(n, breaks[i] - j0 + 1)


class ScanStreamDecoder:
    """Bytes of a scan response (descriptor + packets) -> HQ nodes; counts discarded bytes."""

    def __init__(self, mode: str = "express", expect_descriptor: bool = True,
                 options: StreamOptions = StreamOptions()) -> None:
        if mode not in SCAN_MODES:
            raise ValueError(f"scan mode must be one of {SCAN_MODES}, got {mode!r}")
        self.mode = mode
        self.options = options
        self.descriptor: Descriptor = EXPRESS_DESCRIPTOR if mode == "express" else SCAN_DESCRIPTOR
        self._descriptor_bytes = self.descriptor.encode()
        self._need_descriptor = expect_descriptor
        self._buf = bytearray()
        self._synced = True
        self._last_q6: int | None = None  # standard: angle of the last accepted node
        self._suspect = False  # standard: the node at the front of the buffer awaits confirmation
        self._skip0 = True  # standard resync: offset 0 is known not to start valid nodes
        self._express = ExpressDecoder()
        self.bad_bytes = 0  # bytes discarded while resynchronising
        self.resyncs = 0  # times sync was lost
        self.packets = 0  # valid packets decoded
        self.untrusted_nodes = 0  # standard: valid-looking nodes right before a loss of sync, not published

    @property
    def started(self) -> bool:
        """The response descriptor has been seen (or was not expected)."""
        return not self._need_descriptor

    @property
    def dropped_samples(self) -> int:
        """Samples decoded but not published: express capsules whose successor was lost (their
        angles are unknown); standard nodes right before a loss of sync (their tail may be garbage)."""
        return self._express.dropped_samples + self.untrusted_nodes

    @property
    def packet_len(self) -> int:
        return EXPRESS_CAPSULE_LEN if self.mode == "express" else STANDARD_NODE_LEN

    def feed(self, data: bytes) -> Nodes:
        """Consume ``data``; return the nodes completed by it (possibly none)."""
        if data:
            self._buf += data
        out: list[Nodes] = []
        if self._need_descriptor and not self._find_descriptor():
            return Nodes.empty()
        if self.mode == "standard":
            self._standard(out)
        else:
            self._capsules(out)
        if len(self._buf) > self.options.max_buffer_bytes:  # undecidable garbage: cap memory
            drop = len(self._buf) - self.options.max_buffer_bytes
            self.bad_bytes += drop
            del self._buf[:drop]
        return Nodes.concat(out)

    def flush(self) -> Nodes:
        """End of stream: decode what waits for confirmation (a held node, a capsule's successor)."""
        out: list[Nodes] = []
        if self.mode == "standard":
            if not self._need_descriptor:
                self._standard(out, final=True)
            return Nodes.concat(out)
        if not self._need_descriptor:
            self._capsules(out, final=True)
        out.append(self._express.flush())
        return Nodes.concat(out)

    # ------------------------------------------------------------ descriptor
    def _find_descriptor(self) -> bool:
        i = self._buf.find(self._descriptor_bytes)
        if i < 0:
            keep = DESCRIPTOR_LEN - 1  # a descriptor may be split across reads
            if len(self._buf) > keep:
                self.bad_bytes += len(self._buf) - keep
                del self._buf[:len(self._buf) - keep]
            return False
        self.bad_bytes += i
        del self._buf[:i + DESCRIPTOR_LEN]
        self._need_descriptor = False
        return True

    def _discard(self, n: int) -> None:
        self.bad_bytes += n
        del self._buf[:n]

    # ------------------------------------------------------------ standard nodes
    def _standard(self, out: list[Nodes], final: bool = False) -> None:
        """Standard nodes. The last accepted node is held back until the node after it validates:
        if that fails and valid nodes start inside the held one, it was garbage (e.g. the head of
        a truncated node) and is dropped; otherwise it is emitted.

        The buffer is copied once per call and consumed through a cursor. A clean buffer takes one
        node-aligned validity pass; after the first failure every byte offset is validated at once
        (``_OffsetTable``), so each later chain check and resync search is a lookup or a slice.
        """
        L = STANDARD_NODE_LEN
        max_jump_q6 = int(self.options.max_jump_deg * 64)
        a = np.frombuffer(bytes(self._buf), np.uint8)
        pos = 0  # bytes before the cursor are accepted or discarded
        spans: list[tuple[int, int]] = []  # (offset, node count) of accepted nodes
        tab: _OffsetTable | None = None
        while True:
            if self._synced:
                n = (a.shape[0] - pos) // L
                if n == 0:
                    break
                if tab is None:
                    good, q6 = self._aligned_good(a[pos:pos + n * L].reshape(n, L), max_jump_q6)
                    if good < n:
                        tab = _OffsetTable(a, max_jump_q6, self.options.resync_nodes)
                else:
                    good, q6 = tab.chain_good(pos, n, self._last_q6, max_jump_q6), tab.q6[pos::L]
                emit = (n if final else n - 1) if good == n else max(good - 1, 0)  # hold the last one back
                if emit:
                    spans.append((pos, emit))
                    self._last_q6 = int(q6[emit - 1])
                    self.packets += emit
                    pos += emit * L
                if good == n:
                    break
                self._synced = False
                self._suspect = good >= 1  # node good-1 is suspect
                self._skip0 = True  # offset 0 is the failed (or the held) node
                self.resyncs += 1
                continue
            if tab is None:
                tab = _OffsetTable(a, max_jump_q6, self.options.resync_nodes)
            hit, wait, drop = self._standard_resync(tab, pos, max_jump_q6, final)
            self.bad_bytes += drop
            pos += drop
            rest = min(a.shape[0] - pos, COPY_LIMIT)  # bytes a search may look at
            if self._suspect:
                if hit is not None and 0 < hit <= L:
                    # valid nodes start inside the held node, or right after it without continuing
                    # it: the held node was garbage (e.g. the head of a truncated node)
                    self.bad_bytes += hit
                    pos += hit
                    self._synced = True
                elif (inner := self._inner_continuation(tab, pos, max_jump_q6)) is not None:
                    # a valid node continuing the past starts inside the held one: the held node is
                    # the head of a truncated node joined to the next node's first bytes
                    self.bad_bytes += inner
                    pos += inner
                elif hit is not None or final or rest >= L + L * self.options.resync_nodes + HOLD_SLACK:
                    held_q6 = int(tab.q6[pos])
                    if hit is not None:
                        nxt = int(tab.q6[pos + hit])
                        if not _step_ok_int(held_q6, nxt, max_jump_q6) and (
                                self._last_q6 is None or _step_ok_int(self._last_q6, nxt, max_jump_q6)):
                            self.bad_bytes += L  # what follows continues the past, not the held node
                            pos += L
                            self._suspect = False
                            continue
                    # The held node may be real, or the head of a truncated node whose last bytes are
                    # the garbage that follows: its angle is kept as the reference, its sample is not
                    # published (3 check bits cannot tell the two apart).
                    self._last_q6 = held_q6
                    self.untrusted_nodes += 1
                    self.bad_bytes += L
                    pos += L
                else:
                    break  # wait for enough bytes to decide
                self._suspect = False
                continue
            if hit is None:
                if wait:
                    break
                continue
            self.bad_bytes += hit
            pos += hit
            self._synced = True
        if spans:  # one decode for every node accepted by this call
            parts = [a[p:p + c * L] for p, c in spans]
            raw = parts[0] if len(parts) == 1 else np.concatenate(parts)
            out.append(nd.decode_standard(raw.reshape(-1, L)))
        del self._buf[:pos]

    def _aligned_good(self, raw: np.ndarray, max_jump_q6: int) -> tuple[int, np.ndarray]:
        """Nodes ``raw`` u1[n, 5] in sequence: (count of leading valid, continuous nodes, angles q6)."""
        n = raw.shape[0]
        q6 = _angle_q6(raw)
        ok = nd.standard_valid(raw)
        prev = np.concatenate([[q6[0] if self._last_q6 is None else self._last_q6], q6[:-1]])
        ok &= _step_ok(prev, q6, max_jump_q6) & _start_plausible(raw, q6, prev)
        if self._last_q6 is None:  # the first node has no predecessor to wrap from
            ok[0] = bool(nd.standard_valid(raw[:1])[0] and _start_plausible(raw[:1], q6[:1], None)[0])
        return (n if ok.all() else int(np.argmin(ok))), q6

    def _inner_continuation(self, tab: "_OffsetTable", pos: int, max_jump_q6: int) -> int | None:
        """Offset 1..4 inside the node at ``pos`` where a valid node continuing the last accepted
        node starts and is itself continued by the node after it, or None."""
        if self._last_q6 is None:
            return None
        for k in range(1, STANDARD_NODE_LEN):
            j = pos + k
            if j < tab.link.shape[0] and tab.v[j] and tab.link[j] \
                    and _step_ok_int(self._last_q6, int(tab.q6[j]), max_jump_q6) \
                    and (not tab.s[j] or self._last_q6 - int(tab.q6[j]) > nd.ANGLE_360_Q6 // 2):
                return k
        return None

    def _standard_resync(self, tab: "_OffsetTable", pos: int, max_jump_q6: int,
                         final: bool) -> tuple[int | None, bool, int]:
        """First offset >= 1 after ``pos`` where plausible nodes start again.

        Returns (offset or None, wait for more data, bytes to discard). With no hit, the offsets
        that can no longer start a chain are discarded (unless the held node is still undecided).
        A node closely continuing the last accepted one needs no chain (short runs between bursts
        of garbage); a chain continuing it is preferred over others.
        """
        L = STANDARD_NODE_LEN
        k = self.options.resync_nodes
        span = L * k
        left = tab.size - pos
        rest = min(left, COPY_LIMIT)  # bytes a search may look at
        if rest < L + 1 or (rest < span + 1 and not final):
            return None, not final or rest < L + 1, 0
        window = min(rest, SEARCH_WINDOW + span + L)
        total = window - (L - 1)  # offsets holding a whole node
        m = total if final else max(total - L * (k - 1), 0)  # offsets whose whole chain is visible
        if final:  # beyond the window: no evidence against a chain
            link = np.concatenate([tab.link[pos:pos + max(total - L, 0)], np.ones(span, bool)])
            chain = tab.start[pos:pos + m].copy()
            for j in range(k - 1):
                chain &= link[L * j:L * j + m]
        else:
            chain = tab.chain[pos:pos + m].copy()
        if m and self._skip0:
            chain[0] = False
        if self._last_q6 is not None:
            last = self._last_q6
            q6 = tab.q6[pos:pos + m]
            starts_ok = ~tab.s[pos:pos + m] | (last - q6 > nd.ANGLE_360_Q6 // 2)
            d = np.mod(q6 - last, nd.ANGLE_360_Q6)
            back = d >= nd.ANGLE_360_Q6 - BACK_TOLERANCE_Q6
            cont = chain & starts_ok & ((d <= max_jump_q6) | back)
            if not self._suspect:  # only a whole chain continuing the past may overrule the held node
                near = tab.v[pos:pos + m] & starts_ok & ((d <= int(self.options.near_jump_deg * 64)) | back)
                if m and self._skip0:
                    near[0] = False
                cont |= near
            if cont.any():
                return int(np.argmax(cont)), False, 0
            if self._suspect:
                chain[:L + 1] = False
        if chain.any():
            if not self._suspect:
                self._last_q6 = None  # a chain that does not continue the past: judge it on its own
            return int(np.argmax(chain)), False, 0
        if self._suspect:
            return None, True, 0
        drop = window if final else max(m, 1)
        self._skip0 = False  # the new front has not been tried yet
        return None, not final and left - drop < span + 1, drop

    # ------------------------------------------------------------ express capsules
    def _capsules(self, out: list[Nodes], final: bool = False) -> None:
        L = EXPRESS_CAPSULE_LEN
        while True:
            arr = np.frombuffer(bytes(self._buf if self._synced else self._buf[:COPY_LIMIT]), np.uint8)
            n = arr.shape[0] // L
            if self._synced:
                if n == 0:
                    return
                raw = arr[:n * L].reshape(n, L)
                ok = nd.capsule_valid(raw)
                good = n if ok.all() else int(np.argmin(ok))
                if good:
                    out.append(self._express.push(raw[:good]))
                    self.packets += good
                    del self._buf[:good * L]
                if good == n:
                    return
                self._synced = False
                self.resyncs += 1
                self._discard(1)
                continue
            if arr.shape[0] < L:
                return
            arr = arr[:SEARCH_WINDOW + 2 * L]
            cand = self._capsule_candidates(arr)
            m = arr.shape[0] - L + 1  # offsets that hold a whole capsule
            if cand.size == 0:
                self._discard(m)
                continue
            c0 = int(cand[0])
            if not np.isin(c0 + L, cand):
                # unconfirmed: prefer a confirmed rival overlapping it; else wait for its successor
                rivals = cand[(cand > c0) & (cand < c0 + L) & np.isin(cand + L, cand)]
                if rivals.size:
                    c0 = int(rivals[0])
                elif c0 + 2 * L > len(self._buf) and not final:
                    self._discard(c0)
                    return
            self._discard(c0)
            self._synced = True

    @staticmethod
    def _capsule_candidates(arr: np.ndarray) -> np.ndarray:
        """Offsets where a capsule with valid sync nibbles and checksum starts."""
        L = EXPRESS_CAPSULE_LEN
        m = arr.shape[0] - L + 1
        px = np.concatenate([[0], np.bitwise_xor.accumulate(arr)]).astype(np.uint8)
        idx = np.arange(m)
        cs = px[idx + L] ^ px[idx + 2]
        b0 = arr[:m]
        b1 = arr[1:m + 1]
        stored = (b0 & 0x0F) | ((b1 & 0x0F) << 4)
        return np.flatnonzero(((b0 >> 4) == 0xA) & ((b1 >> 4) == 0x5) & (cs == stored))


class ResponseReader:
    """Extracts one single-mode reply (descriptor + payload) from a byte stream."""

    def __init__(self, descriptor: Descriptor) -> None:
        self.descriptor = descriptor
        self._head = descriptor.encode()
        self._buf = bytearray()
        self.bad_bytes = 0

    def feed(self, data: bytes) -> bytes | None:
        """Consume ``data``; return the payload once complete (bytes before it are counted bad)."""
        self._buf += data
        i = self._buf.find(self._head)
        if i < 0:
            keep = DESCRIPTOR_LEN - 1
            if len(self._buf) > keep:
                self.bad_bytes += len(self._buf) - keep
                del self._buf[:len(self._buf) - keep]
            return None
        if i:
            self.bad_bytes += i
            del self._buf[:i]
        end = DESCRIPTOR_LEN + self.descriptor.size
        if len(self._buf) < end:
            return None
        payload = bytes(self._buf[DESCRIPTOR_LEN:end])
        del self._buf[:end]
        return payload

    @property
    def leftover(self) -> bytes:
        return bytes(self._buf)


INTRUDER_SPAN = 1.5
"""Standard mode: a sample whose two neighbours are less than this many median angle steps apart
sits where no sample fits (a garbage node with a plausible angle, or one out of order)."""


INTRUDER_PASSES = 6  # a garbage burst (up to 32 bytes) holds at most 6 nodes
HEADER_ANGLE_SLACK_Q6 = 3
EDGE_GRID_DEVIATION = 0.25  # steps off the grid that mark the first or last sample as garbage
IRREGULAR_STEP = 0.15  # a step this far (in steps) from one grid step marks a fault nearby
GAP_GRID_DEVIATION = 0.10  # steps off the grid that mark a sample next to a lost node as garbage ...
JITTER_FACTOR = 3.0  # ... or this many times the revolution's median deviation, if more (a device's angle jitter)
HEADER_QUALITY_SLACK = 2  # quality6 units within which a distance's low byte matches a node's first byte
GRID_WINDOW = 9  # samples over which the local phase of the angle grid is averaged


def _steps(a: np.ndarray) -> np.ndarray:
    """Angle steps [q14] between consecutive samples, a wrap through 0 deg counted forward."""
    step = np.diff(a)
    return np.where(step < -(1 << 15), step + (1 << 16), step)


def _grid_deviation(a: np.ndarray, step: float) -> np.ndarray:
    """Offset of each angle ``a`` [q14] from the revolution's sample grid (spacing ``step``), in
    steps (-0.5..0.5), against the grid's local phase (circular mean over GRID_WINDOW samples,
    which follows slow changes of the motor speed)."""
    phase = 2.0 * np.pi * ((a - a[0]) % (1 << 16)) / step
    c, s = np.cos(phase), np.sin(phase)
    k = np.ones(GRID_WINDOW) / GRID_WINDOW
    ref = np.arctan2(np.convolve(s, k, "same"), np.convolve(c, k, "same"))
    return np.angle(np.exp(1j * (phase - ref))) / (2.0 * np.pi)
"""Standard mode: q6 units (1/64 deg) within which a distance's high byte matches the next angle."""


def drop_intruders(nodes: Nodes) -> tuple[Nodes, int]:
    """Remove samples of one standard-mode revolution that do not fit its even angular spacing.

    Standard nodes carry only 3 check bits, so garbage can decode as a node whose angle falls
    inside the expected window. The device samples at a constant rate, so consecutive real
    samples are one step apart: a sample inserted between two real ones leaves its neighbours
    about one step apart instead of two. Returns (kept nodes, count dropped)."""
    n = len(nodes)
    if n < 8:
        return nodes, 0
    a = nodes.angle_z_q14.astype(np.int64)
    step = _steps(a)
    med = float(np.median(step))
    if med <= 0:
        return nodes, 0
    dev = np.abs(_grid_deviation(a, med))
    bad = np.zeros(n, bool)
    bad[[0, -1]] = dev[[0, -1]] > EDGE_GRID_DEVIATION  # the ends have one neighbour: the grid decides
    for _ in range(INTRUDER_PASSES):
        # An inserted sample leaves its neighbours one step apart (span < 1.5 steps) and a sample
        # out of order steps back; either flags a real neighbour too, so of each flagged sample and
        # its two neighbours the one farthest from the revolution's angle grid goes (a burst takes
        # several passes).
        idx = np.flatnonzero(~bad)
        step = _steps(a[idx])
        span = np.zeros(idx.size)
        span[1:-1] = step[1:] + step[:-1]  # a[i+1] - a[i-1]
        cand = np.zeros(idx.size, bool)
        cand[1:-1] = span[1:-1] < INTRUDER_SPAN * med
        back = step < 0
        cand[:-1] |= back
        cand[1:] |= back
        if not cand.any():
            break
        d = np.concatenate([[-1.0], dev[idx], [-1.0]])  # padded: d[j + 1] is sample j
        at = np.flatnonzero(cand)
        trio = np.stack([d[at], d[at + 1], d[at + 2]])  # samples at - 1, at, at + 1
        bad[idx[at + np.argmax(trio, axis=0) - 1]] = True
    idx = np.flatnonzero(~bad)
    step = np.diff(a[idx])
    step = np.where(step < -(1 << 15), step + (1 << 16), step)
    m = idx.size
    # A lost node's slot is the only place where a garbage node can hide without crowding its
    # neighbours: anywhere inside the gap, splitting it into two odd steps (e.g. 1.3 + 0.7). Real
    # samples keep to the revolution's angle grid there too, garbage lands on it by chance: a sample
    # beside a step that is not one grid step, farther than GAP_GRID_DEVIATION steps from the grid,
    # is dropped.
    gap = np.zeros(m, bool)  # a node is missing right after this sample
    gap[:-1] = step > INTRUDER_SPAN * med
    gap[-1] = m > 1 and float(np.median(np.abs(dev[idx]))) < GAP_GRID_DEVIATION and \
        ((1 << 16) - a[idx[-1]] + a[idx[0]]) % (1 << 16) > INTRUDER_SPAN * med  # lost before the wrap
    odd = np.zeros(m, bool)  # a step to a neighbour is not one grid step: a node is missing near here
    odd[:-1] = np.abs(step / med - 1.0) > IRREGULAR_STEP
    odd[-1] = gap[-1]
    beside = odd.copy()
    beside[1:] |= odd[:-1]
    # a real device's angles jitter about the grid (the scan model: +-0.1 standard step): a fixed
    # 0.1 step would drop 2.4 % of a clean stream; the garbage this lets through is left to the scene
    # check (drop_unexplained)
    off_grid = max(GAP_GRID_DEVIATION, JITTER_FACTOR * float(np.median(np.abs(dev[idx]))))
    bad[idx[beside & (np.abs(dev[idx]) > off_grid)]] = True
    # Before a lost node, a truncated node's head joined to the first bytes of the next packet (or to
    # garbage) decodes with the right angle and a distance made of what followed: the next node's
    # first byte (S/!S bits, its quality) as the low byte, and its angle's low bits or garbage as the
    # high byte: drop it when the low byte is such a first byte, or when both bytes are a header.
    if gap.any():
        d = nodes.dist_mm_q2[idx].astype(np.int64)
        lo, hi = d & 0xFF, (d >> 8) & 0xFF
        q6 = (a[idx] * 90 + 255) >> 8  # the node's own angle (q14 was derived from it)
        expect = (q6 + int(round(med * 90 / 256))) & 0x7F
        near = np.abs(((hi >> 1) - expect + 64) % 128 - 64) <= HEADER_ANGLE_SLACK_Q6
        first_byte = (d < 1 << 16) & ((lo & 1) != ((lo >> 1) & 1))
        quality6 = nodes.quality[idx].astype(np.int64) >> 2
        typical = int(np.median(quality6[quality6 > 0])) if (quality6 > 0).any() else 0
        own_quality = np.abs((lo >> 2) - typical) <= HEADER_QUALITY_SLACK
        header = gap & first_byte & ((((hi & 1) == 1) & near) | own_quality)
        bad[idx[header]] = True
    if not bad.any():
        return nodes, 0
    keep = ~bad
    flag = nodes.flag[keep].copy()
    if nodes.flag[0] & 1 and not keep[0]:
        flag[0] |= 1
    kept = Nodes(nodes.angle_z_q14[keep], nodes.dist_mm_q2[keep], nodes.quality[keep], flag)
    return kept, int(bad.sum())


@dataclass(frozen=True)
class Revolution:
    """One full turn of HQ nodes; ``stamp`` [s] = time of the first sample, ``scan_time`` [s]."""

    nodes: Nodes
    stamp: float
    scan_time: float


Q14_180 = 1 << 15  # 180 deg in q14 units
WRAP_FLAG_SLACK = 16  # samples between an angle wrap and a start flag that still belong together


SCAN_TIME_PLAUSIBLE = (0.75, 2.0)  # measured revolution time / (samples x sample period) accepted


class RevolutionAssembler:
    """Cuts a node stream at start flags (bit 0) into revolutions.

    The partial revolution before the first start flag is dropped, and so are revolutions with
    fewer than ``min_samples`` nodes (a stream break). Sample times are estimated from the
    arrival time of each batch (its last node) and the sample period (``sample_period_s`` until
    one revolution has been measured).
    """

    def __init__(self, sample_period_s: float = 1.0 / 4000.0, min_samples: int = 50,
                 max_samples: int = 8192) -> None:
        self.sample_period_s = sample_period_s
        self.min_samples = min_samples
        self.max_samples = max_samples
        self._parts: list[Nodes] = []
        self._count = 0
        self._stamp: float | None = None  # time of the current revolution's first sample
        self.dropped = 0  # revolutions dropped (too short / too long)
        self.restored_flags = 0  # revolution starts found from an angle wrap whose flag was lost
        self._last_q14: int | None = None  # angle of the last sample pushed

    def reset(self) -> None:
        self._parts = []
        self._count = 0
        self._stamp = None
        self._last_q14 = None

    def push(self, batch: Nodes, t_last_s: float) -> list[Revolution]:
        """Add a batch whose last node arrived at ``t_last_s``; return completed revolutions."""
        n = len(batch)
        if n == 0:
            return []
        out: list[Revolution] = []
        starts = self._starts(batch)
        prev = 0
        for s in starts.tolist():
            t_s = t_last_s - (n - 1 - s) * self.sample_period_s
            if self._stamp is not None:
                if s > prev:
                    self._append(batch.slice(prev, s))
                rev = self._finish(t_s)
                if rev is not None:
                    out.append(rev)
            self._parts, self._count = [], 0
            self._stamp = t_s
            prev = s
        if self._stamp is not None:
            self._append(batch.slice(prev, n))
            if self._count > self.max_samples:  # flags lost: do not grow without bound
                self.dropped += 1
                self.reset()
        return out

    def _starts(self, batch: Nodes) -> np.ndarray:
        """Indices of revolution starts in ``batch``: the start flags, plus any wrap through 0 deg
        (the angle falls by more than 180 deg) whose flag was lost with a dropped packet, unless a
        flag is within ``WRAP_FLAG_SLACK`` samples of it (angle jitter at 0 deg)."""
        q14 = batch.angle_z_q14.astype(np.int64)
        prev = np.concatenate([[q14[0] if self._last_q14 is None else self._last_q14], q14[:-1]])
        wraps = np.flatnonzero(prev - q14 > Q14_180)
        self._last_q14 = int(q14[-1])
        flags = np.flatnonzero(batch.flag & 1)
        if wraps.size:
            if flags.size:
                j = np.clip(np.searchsorted(flags, wraps), 1, flags.size) - 1
                near = np.abs(flags[j] - wraps) <= WRAP_FLAG_SLACK
                j2 = np.clip(j + 1, 0, flags.size - 1)
                near |= np.abs(flags[j2] - wraps) <= WRAP_FLAG_SLACK
                wraps = wraps[~near]
            if wraps.size:
                self.restored_flags += int(wraps.size)
                return np.union1d(flags, wraps)
        return flags

    def _append(self, part: Nodes) -> None:
        self._parts.append(part)
        self._count += len(part)

    def _finish(self, t_next_s: float) -> Revolution | None:
        if self._count < self.min_samples or self._stamp is None:
            self.dropped += 1
            return None
        nodes = Nodes.concat(self._parts)
        model = len(nodes) * self.sample_period_s  # the device samples at a fixed rate
        scan_time = t_next_s - self._stamp
        if SCAN_TIME_PLAUSIBLE[0] * model <= scan_time <= SCAN_TIME_PLAUSIBLE[1] * model:
            # measured (lost packets make it longer than the model): it refines the per-sample period
            self.sample_period_s = 0.8 * self.sample_period_s + 0.2 * (scan_time / len(nodes))
        else:
            # batches that waited in the port's buffer (a busy host) arrive together: their arrival
            # times say little about when they were sampled (0 s or a third off was seen at load 27)
            scan_time = model
        return Revolution(nodes, self._stamp, scan_time)


EXPLAIN_MM = 150.0
"""Standard mode: a return within this (plus range noise) of an adjacent return in its own revolution is
explained by it (half the 0.3 m a published sample may be off: a neighbour 0.15 m off its own surface
cannot lend its support to garbage 0.3 m off)."""
SMOOTH_SPAN_MM = 1200.0
"""... and one between its two neighbours when they differ by at most this (a surface seen at a
grazing angle); a bigger step is a depth edge, where a sample between the sides is not vouched for."""
SHIFT_STEP_DEG = 0.25  # resolution of the search for the rotation between two revolutions
SHIFT_MATCH_MM = 60.0  # a return matches the other revolution's nearest-angle return this closely
WINDOW_SLACK_STEPS = 1.5  # angle steps added to the search window (grid phase, rotation resolution)
RANGE_NOISE_FRAC = 0.02  # A1M8 range noise bound, fraction of the range (datasheet: 1 % < 3 m, 2-2.5 % beyond)
REFERENCE_MARGIN_MM = 50.0  # added to the motion and the noise of both looks when matching the reference


def rotation_between(a_deg: np.ndarray, r_mm: np.ndarray, ref_a_deg: np.ndarray, ref_r_mm: np.ndarray,
                     max_deg: float) -> float:
    """Angle shift s [deg] that best maps a revolution onto the one before it (the return at ``a`` is
    the reference's at ``a + s``): the lidar's rotation between the two, from the range profiles
    (most returns matching the reference's nearest-angle return within SHIFT_MATCH_MM). Inputs are
    returns only, the reference sorted by angle."""
    if a_deg.size == 0 or ref_a_deg.size < 2:
        return 0.0
    bins = int(round(360.0 / SHIFT_STEP_DEG))
    centre = np.arange(bins) * SHIFT_STEP_DEG  # the reference's nearest return at every bin, once
    j = np.searchsorted(ref_a_deg, centre) % ref_a_deg.size
    jm = (j - 1) % ref_a_deg.size
    closer = np.abs((ref_a_deg[j] - centre + 180.0) % 360.0 - 180.0) <= np.abs((ref_a_deg[jm] - centre + 180.0) % 360.0 - 180.0)
    ref_at = ref_r_mm[np.where(closer, j, jm)]
    every = max(a_deg.size // 160, 1)  # a subsample is enough to find the shift
    probe = np.rint(a_deg[::every] / SHIFT_STEP_DEG).astype(np.int64)
    pr = r_mm[::every]
    k = int(max_deg / SHIFT_STEP_DEG)
    shifts = np.arange(-k, k + 1)
    got = ref_at[(probe[None, :] + shifts[:, None]) % bins]
    score = (np.abs(got - pr[None, :]) <= SHIFT_MATCH_MM + RANGE_NOISE_FRAC * pr[None, :]).sum(axis=1)
    ties = np.flatnonzero(score == score.max())
    return float(shifts[ties[np.argmin(np.abs(shifts[ties]))]] * SHIFT_STEP_DEG)  # the smallest motion among equals


def drop_unexplained(nodes: Nodes, reference: Nodes | None, dt_s: float, max_speed_mps: float,
                     max_turn_radps: float) -> tuple[Nodes, int]:
    """Remove standard-mode returns that neither their own revolution nor the one before vouches for.

    No packet check can catch a truncated node whose last 1-2 bytes are garbage that keeps the next
    node aligned: its angle, quality and check bits are real, only its distance is random. The
    scene can: a real surface shows in adjacent samples (within EXPLAIN_MM, or between two
    neighbours on a smooth surface) or, for a thin object or an edge, in the previous revolution
    near the same place. So a return unexplained by its neighbours is kept only if the reference
    revolution (``dt_s`` earlier) has a return within the motion the lidar can make in that time
    (``max_speed_mps``, ``max_turn_radps``): at the angle the range profiles' best alignment gives
    (``rotation_between``) +- the bearing a translation can change (asin(v dt / r)) + slack, and
    within v dt + both looks' range noise + REFERENCE_MARGIN_MM. Without a reference every unexplained return is
    held back. Returns (kept nodes, count dropped)."""
    n = len(nodes)
    if n < 3:
        return nodes, 0
    r = nodes.dist_mm()
    a = nodes.angles_deg()
    ret = r > 0
    prev_r, next_r = np.roll(r, 1), np.roll(r, -1)
    tol = EXPLAIN_MM + RANGE_NOISE_FRAC * r
    near_prev = (prev_r > 0) & (np.abs(r - prev_r) <= tol)
    near_next = (next_r > 0) & (np.abs(r - next_r) <= tol)
    both = (prev_r > 0) & (next_r > 0) & (np.abs(prev_r - next_r) <= SMOOTH_SPAN_MM)
    between = both & (r >= np.minimum(prev_r, next_r) - tol) & (r <= np.maximum(prev_r, next_r) + tol)
    suspect = np.flatnonzero(ret & ~(near_prev | near_next | between))
    if suspect.size == 0:
        return nodes, 0
    bad = np.zeros(n, bool)
    ra, rr = (reference.angles_deg(), reference.dist_mm()) if reference is not None else (None, None)
    if ra is None or not (rr > 0).sum() >= 2 or not 0.0 < dt_s:
        bad[suspect] = True
    else:
        keep_ref = rr > 0
        ra, rr = ra[keep_ref], rr[keep_ref]
        order = np.argsort(ra, kind="stable")
        ra, rr = ra[order], rr[order]
        step = 360.0 / max(n, 1)
        turn = min(np.degrees(max_turn_radps * dt_s), 180.0)
        shift = rotation_between(a[ret], r[ret], ra, rr, turn)
        move_mm = max_speed_mps * dt_s * 1000.0
        rs = r[suspect]
        half = np.degrees(np.arcsin(np.minimum(move_mm / rs, 1.0))) + WINDOW_SLACK_STEPS * step
        centre = a[suspect] + shift
        tol = REFERENCE_MARGIN_MM + move_mm + 2.0 * RANGE_NOISE_FRAC * rs  # the same surface, moved
        # every reference return within the window: sorted angles, so a range per suspect (wrapped)
        d = np.abs((ra[None, :] - centre[:, None] + 180.0) % 360.0 - 180.0)  # suspects are few
        vouched = ((d <= half[:, None]) & (np.abs(rr[None, :] - rs[:, None]) <= tol[:, None])).any(axis=1)
        bad[suspect[~vouched]] = True
    if not bad.any():
        return nodes, 0
    keep = ~bad
    flag = nodes.flag[keep].copy()
    if nodes.flag[0] & 1 and not keep[0] and flag.size:
        flag[0] |= 1
    return Nodes(nodes.angle_z_q14[keep], nodes.dist_mm_q2[keep], nodes.quality[keep], flag), int(bad.sum())
