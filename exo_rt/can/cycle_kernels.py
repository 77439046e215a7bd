"""numba kernels of the daemon's per-cycle bus work (tables built by ``exo_rt.can.cycletable``).

``rx_batch`` takes a batch of received frames (message index, length, port, raw bytes) and does
for each, in order, what ``CanHardware._on_frame`` does on the generic path: E2E check (CRC-8
H2F over the data id and the payload with the CRC field's bits zeroed, then the counter:
first / +1 / gap / repeat / stale, ``exo_rt.can.e2e.E2EChecker.check``), decode of the signals the
signal map uses (raw bits by start, length, byte order, sign; ``raw * scale + offset`` as
cantools computes it), the store into the measurement, and the per-node, per-slot and per-port
counts. ``tx_encode`` encodes a cycle's outgoing frames (``Codec.encode_seq``'s arithmetic) and
fills in counter and CRC (``E2EProtector.protect``). Both are pinned bit for bit to the generic
path by tests/test_cycle_table.py.

Importing the module compiles the kernels (explicit signatures) or loads them from numba's cache:
``exo_rt.control.compiled.warm_up`` does it before the daemon reports ready.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# columns of the message table (int64, one row per receive message)
M_LEN, M_E2E, M_NODE, M_SLOT, M_AGE, M_BUDGET, M_ENODE, M_CRC, M_CTR, M_START, M_TFIRST, M_TCOUNT = range(12)
M_COLS = 12
# columns of the signal table (int64): shift, length, big endian, signed, float, kind, raw range
S_SHIFT, S_LEN, S_BIG, S_SIGNED, S_FLOAT, S_KIND, S_RLO, S_RHI = range(8)
S_COLS = 8
# columns of the signal table (float64): scale, offset, physical range (the encoder's)
F_SCALE, F_OFFSET, F_LO, F_HI = range(4)
F_COLS = 4
KIND_RAW, KIND_SCALED = 0, 1  # raw value as is; raw * scale (+ offset when offset != 0)
# columns of the target table (int64): signal row, into the int block (1) or the float block (0),
# destination index, scaled by the map (1)
T_SIG, T_INT, T_DEST, T_SCALED = range(4)
T_COLS = 4
# offsets into the int64 state block (``off`` array)
(O_TRK_CTR, O_TRK_FRESH, O_NODECNT, O_NODE_LAST, O_MSG_LAST, O_SLOT_CYCLE, O_SLOT_LATE, O_SEEN,
 O_PORT_E2E, O_E2E_ERR, O_E2E_TOT) = range(11)
N_OFF = 11
# per E2E node, six counters (NodeCounters order)
C_OK, C_SKIPPED, C_LOST, C_REPEATED, C_STALE, C_CORRUPTED = range(6)
MAX_DLC = 64


@njit(cache=True, inline="always")
def _raw(data, base, nbytes, shift, length, big):  # pragma: no cover - compiled
    """Raw bits of a field: bit j is bit shift + j of the payload read as one integer in the
    field's byte order (``Codec``/``RawField``)."""
    r = np.uint64(0)
    j = 0
    while j < length:
        pos = shift + j
        bi = pos >> 3
        if big:
            bi = nbytes - 1 - bi
        o = pos & 7
        take = 8 - o
        if take > length - j:
            take = length - j
        b = (np.uint64(data[base + bi]) >> np.uint64(o)) & np.uint64((1 << take) - 1)
        r |= b << np.uint64(j)
        j += take
    return r


@njit(cache=True, inline="always")
def _value(data, base, nbytes, srow, sig_i, sig_f):  # pragma: no cover - compiled
    shift, length = sig_i[srow, S_SHIFT], sig_i[srow, S_LEN]
    r = _raw(data, base, nbytes, shift, length, sig_i[srow, S_BIG] != 0)
    if sig_i[srow, S_FLOAT] != 0:
        if length == 32:
            v = np.float64(np.array([np.uint32(r)]).view(np.float32)[0])
        else:
            v = np.array([r]).view(np.float64)[0]
    elif sig_i[srow, S_SIGNED] != 0:
        x = np.int64(r)
        if x >> (length - 1) & 1:
            x -= np.int64(1) << length
        v = np.float64(x)
    else:
        v = np.float64(r)
    if sig_i[srow, S_KIND] == KIND_SCALED:
        v = v * sig_f[srow, F_SCALE]
        off = sig_f[srow, F_OFFSET]
        if off != 0.0:
            v = v + off
    return v


@njit("i8(i8, i8[:], i8[:], i8[:], u1[:], i8, i8, i8, i8[:, :], i8[:, :], f8[:, :], i8[:, :], "
      "f8[:, :], u1[:, :], f8[:, :], i8[:], i8[:], f8[:], i8[:], f8[:], u1[:], i8[:])",
      cache=True, nogil=True)
def rx_batch(n, fmi, flen, fpi, fdata, cycle, late, n_reads, mt, sig_i, sig_f, tgt_i, tgt_f, keep,
             wire, st, off, fdest, idest, wire_acc, crc_table, out):  # pragma: no cover - compiled
    """Frames 0..n-1 of the batch, in order (module docstring). ``out`` = [slots completed,
    usable frames counted for cycle ``cycle``] (``late``: counted for no cycle). Returns the
    number of frames rejected (CRC, length, counter)."""
    rejected = 0
    completed = 0
    usable = 0
    for i in range(n):
        mi = fmi[i]
        pi = fpi[i]
        ln = flen[i]
        base = i * MAX_DLC
        wire_acc[pi] += wire[mi, pi]
        nb = mt[mi, M_LEN]
        node = mt[mi, M_NODE]
        bad = False
        if mt[mi, M_E2E] != 0:
            cn = off[O_NODECNT] + 6 * mt[mi, M_ENODE]
            ok = ln == nb
            if ok:
                c = mt[mi, M_START]
                for b in range(nb):
                    c = crc_table[c ^ (fdata[base + b] & keep[mi, b])]
                crow = mt[mi, M_CRC]
                got = _raw(fdata, base, nb, sig_i[crow, S_SHIFT], sig_i[crow, S_LEN], sig_i[crow, S_BIG] != 0)
                ok = got == np.uint64(c ^ 0xFF)
            if not ok:
                st[cn + C_CORRUPTED] += 1
                bad = True
            else:
                crow = mt[mi, M_CTR]
                clen = sig_i[crow, S_LEN]
                ctr = np.int64(_raw(fdata, base, nb, sig_i[crow, S_SHIFT], clen, sig_i[crow, S_BIG] != 0))
                mask = (np.int64(1) << clen) - 1
                last = st[off[O_TRK_CTR] + mi]
                step = np.int64(1)
                if last >= 0:
                    step = (ctr - last) & mask
                if step == 0:
                    if cycle - st[off[O_TRK_FRESH] + mi] >= mt[mi, M_BUDGET]:
                        st[cn + C_STALE] += 1
                    else:
                        st[cn + C_REPEATED] += 1
                    bad = True
                else:
                    st[off[O_TRK_CTR] + mi] = ctr
                    st[off[O_TRK_FRESH] + mi] = cycle
                    if step == 1:
                        st[cn + C_OK] += 1
                    else:
                        st[cn + C_SKIPPED] += 1
                        st[cn + C_LOST] += step - 1
        elif ln != nb:
            bad = True
        if bad:
            st[off[O_PORT_E2E] + pi] += 1
            st[off[O_E2E_ERR] + node] += 1
            st[off[O_E2E_TOT] + node] += 1
            rejected += 1
            continue
        t0 = mt[mi, M_TFIRST]
        for t in range(t0, t0 + mt[mi, M_TCOUNT]):
            v = _value(fdata, base, nb, tgt_i[t, T_SIG], sig_i, sig_f)
            if tgt_i[t, T_SCALED] != 0:
                v = v * tgt_f[t, 0] + tgt_f[t, 1]
            if tgt_i[t, T_INT] != 0:
                idest[tgt_i[t, T_DEST]] = np.int64(v)
            else:
                fdest[tgt_i[t, T_DEST]] = v
        slot = mt[mi, M_SLOT]
        if slot >= 0:
            st[off[O_SLOT_CYCLE] + slot] = cycle
        st[off[O_NODE_LAST] + node] = n_reads
        age = mt[mi, M_AGE]
        if age >= 0:
            st[off[O_MSG_LAST] + age] = n_reads
        usable += 1
        if late != 0:
            if slot >= 0:
                st[off[O_SLOT_LATE] + slot] += 1
            continue
        if slot >= 0 and st[off[O_SEEN] + slot] != cycle:
            st[off[O_SEEN] + slot] = cycle
            completed += 1
    out[0] = completed
    out[1] = usable
    return rejected


@njit(cache=True, inline="always")
def _put(buf, base, nbytes, shift, length, big, raw):  # pragma: no cover - compiled
    """OR ``raw`` (masked to ``length`` bits) into the field's bits (the inverse of ``_raw``)."""
    j = 0
    r = raw
    while j < length:
        pos = shift + j
        bi = pos >> 3
        if big:
            bi = nbytes - 1 - bi
        o = pos & 7
        take = 8 - o
        if take > length - j:
            take = length - j
        m = (1 << take) - 1
        b = np.uint8(((r >> np.uint64(j)) & np.uint64(m)) << np.uint64(o))
        buf[base + bi] = (buf[base + bi] & np.uint8(~(m << o) & 0xFF)) | b
        j += take


@njit(cache=True)
def _tx_encode(frames, nf, tm, sig_i, sig_f, vals, buf, counters, keep, crc_table, status):  # pragma: no cover
    """``tx_encode`` of ``frames[:nf]``."""
    refused = 0
    for k in range(nf):
        f = frames[k]
        nb = tm[f, 0]
        s0, ns, v0 = tm[f, 1], tm[f, 2], tm[f, 3]
        base = f * MAX_DLC
        status[f] = 0
        fine = True
        for s in range(s0, s0 + ns):
            a = vals[v0 + s - s0]
            if not (sig_f[s, F_LO] <= a <= sig_f[s, F_HI]):
                fine = False
        if not fine:
            status[f] = 1
            refused += 1
            continue
        for b in range(nb):
            buf[base + b] = 0
        for s in range(s0, s0 + ns):
            a = vals[v0 + s - s0]
            length = sig_i[s, S_LEN]
            if sig_i[s, S_FLOAT] != 0:
                x = a if sig_i[s, S_KIND] == KIND_RAW else (a - sig_f[s, F_OFFSET]) / sig_f[s, F_SCALE]
                if length == 32:
                    raw = np.uint64(np.array([np.float32(x)]).view(np.uint32)[0])
                else:
                    raw = np.array([x]).view(np.uint64)[0]
            else:
                if sig_i[s, S_KIND] == KIND_RAW:
                    x = a
                elif sig_f[s, F_OFFSET] == 0.0:
                    x = a / sig_f[s, F_SCALE]
                else:
                    x = (a - sig_f[s, F_OFFSET]) / sig_f[s, F_SCALE]
                r = np.int64(np.rint(x))
                if r < sig_i[s, S_RLO]:
                    r = sig_i[s, S_RLO]
                elif r > sig_i[s, S_RHI]:
                    r = sig_i[s, S_RHI]
                raw = np.uint64(r & ((np.int64(1) << length) - 1))  # two's complement in length bits
            _put(buf, base, nb, sig_i[s, S_SHIFT], length, sig_i[s, S_BIG] != 0, raw)
        if tm[f, 4] != 0:
            crow = tm[f, 5]
            clen = sig_i[crow, S_LEN]
            mask = (np.int64(1) << clen) - 1
            _put(buf, base, nb, sig_i[crow, S_SHIFT], clen, sig_i[crow, S_BIG] != 0,
                 np.uint64(counters[f] & mask))
            counters[f] = (counters[f] + 1) & mask
            rrow = tm[f, 6]
            c = tm[f, 7]
            for b in range(nb):
                c = crc_table[c ^ (buf[base + b] & keep[f, b])]
            _put(buf, base, nb, sig_i[rrow, S_SHIFT], sig_i[rrow, S_LEN], sig_i[rrow, S_BIG] != 0,
                 np.uint64(c ^ 0xFF))
    return refused


@njit("i8(i8[:], i8[:, :], i8[:, :], f8[:, :], f8[:], u1[:], i8[:], u1[:, :], u1[:], u1[:])",
      cache=True, nogil=True)
def tx_encode(frames, tm, sig_i, sig_f, vals, buf, counters, keep, crc_table, status):  # pragma: no cover
    """Encode the frames ``frames`` (rows of the tx table ``tm``: length, first signal row, signal
    count, first value, E2E, counter row, CRC row, CRC start register; counters per frame) into
    ``buf`` (MAX_DLC bytes per row of ``tm``). A frame with a value outside its signal's range
    or not finite is not encoded (``status[f] = 1``: the caller takes the generic path, which
    clamps or refuses it exactly as ``Codec`` does); 0 otherwise. Returns the frames refused."""
    return _tx_encode(frames, frames.shape[0], tm, sig_i, sig_f, vals, buf, counters, keep, crc_table, status)


# results of ``parse_datagram`` (``res``)
R_POS, R_READ, R_FILTERED, R_BAD, R_NERR = range(5)


@njit("i8(u1[:], i8, i8[:], i8[:], i8[:], i8, i8, i8, i8, i8[:], i8[:], i8[:], u1[:], i8[:])",
      cache=True, nogil=True)
def parse_datagram(dg, pos, acc_ids, acc_mi, ext_of, fd_ok, pi, nb, cap, fmi, flen, fpi, fdata,
                   res):  # pragma: no cover - compiled
    """The frames of one Cannelloni v2 DATA datagram (``exo_rt.can.mcast``; header checked by
    the caller) from byte ``pos`` on into the receive batch (``nb`` frames in it, room for
    ``cap``), as ``McastBus.recv_batch`` + ``CanPort.recv`` + ``CanHardware._take`` hand them in:
    ids not in ``acc_ids`` (sorted, the bus's ``accept_ids``; ``acc_mi`` their message rows,
    ``ext_of`` the rows' 29-bit flag) are filtered, CAN FD frames dropped on a classic bus, every
    other data frame counted as read and kept if its id and id type are a message's. A malformed
    frame ends the datagram (counted). Error frames are only counted: the caller makes them bus
    events. Returns the new ``nb``; ``res[R_POS]`` is where to resume when the batch filled
    (-1: the datagram is done)."""
    n = dg.shape[0]
    count = (np.int64(dg[3]) << 8) | np.int64(dg[4])
    for i in range(5):
        res[i] = 0
    res[R_POS] = -1
    p = 5
    for _ in range(count):
        if p + 5 > n:
            if p >= pos:
                res[R_BAD] += 1
            return nb
        start = p
        cid = (np.int64(dg[p]) << 24) | (np.int64(dg[p + 1]) << 16) | (np.int64(dg[p + 2]) << 8) | np.int64(dg[p + 3])
        ln = np.int64(dg[p + 4])
        p += 5
        fd = False
        if ln & 0x80:
            fd = True
            ln &= 0x7F
            p += 1
            bad = ln > 64
        else:
            bad = ln > 8
        end = p + ln
        if bad or end > n:
            res[R_BAD] += 1
            return nb
        if start < pos:  # taken in by an earlier call (the batch was full)
            p = end
            continue
        if cid & 0x20000000:  # an error frame (CAN_ERR_FLAG)
            res[R_NERR] += 1
            p = end
            continue
        j = np.searchsorted(acc_ids, cid & 0x1FFFFFFF)
        if j >= acc_ids.shape[0] or acc_ids[j] != (cid & 0x1FFFFFFF):
            res[R_FILTERED] += 1
            p = end
            continue
        if fd and fd_ok == 0:
            p = end
            continue
        if nb == cap:
            res[R_POS] = start
            return nb
        res[R_READ] += 1
        ext = (cid >> 31) & 1
        arb = cid & 0x1FFFFFFF if ext else cid & 0x7FF
        if arb != acc_ids[j]:
            j = np.searchsorted(acc_ids, arb)
            if j >= acc_ids.shape[0] or acc_ids[j] != arb:
                p = end
                continue
        mi = acc_mi[j]
        if ext == ext_of[mi]:
            fmi[nb] = mi
            flen[nb] = ln
            fpi[nb] = pi
            b = nb * MAX_DLC
            for i in range(ln):
                fdata[b + i] = dg[p + i]
            nb += 1
        p = end
    return nb


@njit("i8(i8[:], i8, i8[:, :], i8[:, :], f8[:, :], f8[:], u1[:], i8[:], u1[:, :], u1[:], u1[:], i8[:], "
      "u1[:, :], i8[:], u1[:, :], i8[:], i8[:], i8[:], f8[:], f8[:])", cache=True, nogil=True)
def tx_datagrams(frames, nf, tm, sig_i, sig_f, vals, buf, counters, keep, crc_table, status, rport, heads,
                 hlen, dg, dglen, dgcnt, maxpay, wire_row, wire_acc):  # pragma: no cover - compiled
    """``tx_encode`` of ``frames[:nf]``, then each port's frames, in order, as the records of one
    Cannelloni datagram (``exo_rt.can.mcast``: ``heads[f, :hlen[f]]`` the record header, then the
    payload) into ``dg[port]`` after its 5 header bytes (the bus fills those when it sends):
    ``dglen`` / ``dgcnt`` per port its bytes and frames, ``wire_acc[port] += wire_row[f]`` per
    frame as ``CanHardware._queue_fast`` adds it. What ``McastBus.stage`` would not put in one
    datagram (more than ``maxpay[port]`` bytes) or a frame ``tx_encode`` refused leaves ``dg``,
    ``dglen``, ``dgcnt`` and ``wire_acc`` as they were: returns the frames refused, -1 for a
    datagram that does not fit (the caller stages the encoded frames one by one), 0 when built."""
    refused = _tx_encode(frames, nf, tm, sig_i, sig_f, vals, buf, counters, keep, crc_table, status)
    if refused:
        return refused
    for p in range(dglen.shape[0]):
        dglen[p] = 5
        dgcnt[p] = 0
    for k in range(nf):  # McastBus.fits: a frame after the first needs 6 + its bytes left
        f = frames[k]
        p = rport[f]
        if dgcnt[p] > 0 and dglen[p] + 6 + tm[f, 0] > maxpay[p]:
            for q in range(dglen.shape[0]):
                dglen[q] = 0
                dgcnt[q] = 0
            return -1
        dglen[p] += hlen[f] + tm[f, 0]
        dgcnt[p] += 1
    for p in range(dglen.shape[0]):
        dglen[p] = 5
        dgcnt[p] = 0
    for k in range(nf):
        f = frames[k]
        p = rport[f]
        o = dglen[p]
        for i in range(hlen[f]):
            dg[p, o + i] = heads[f, i]
        o += hlen[f]
        nb = tm[f, 0]
        base = f * MAX_DLC
        for i in range(nb):
            dg[p, o + i] = buf[base + i]
        dglen[p] = o + nb
        dgcnt[p] += 1
        wire_acc[p] += wire_row[f]
    return 0


# ``rx_datagram``'s results (``res``): parse_datagram's scratch, rx_batch's out, the totals
X_READ, X_FILTERED, X_BAD, X_NERR, X_COMPLETED, X_USABLE = 10, 11, 12, 13, 14, 15
N_RES = 16


@njit("i8(u1[:], i8, i8[:], i8[:], i8[:], i8, i8, i8, i8[:], i8[:], i8[:], u1[:], i8[:], i8, i8, i8, "
      "i8[:, :], i8[:, :], f8[:, :], i8[:, :], f8[:, :], u1[:, :], f8[:, :], i8[:], i8[:], f8[:], i8[:], "
      "f8[:], u1[:])", cache=True, nogil=True)
def rx_datagram(dg, n, acc_ids, acc_mi, ext_of, fd_ok, pi, cap, fmi, flen, fpi, fdata, res, cycle, late,
                n_reads, mt, sig_i, sig_f, tgt_i, tgt_f, keep, wire, st, off, fdest, idest, wire_acc,
                crc_table):  # pragma: no cover - compiled
    """One datagram ``dg[:n]`` (header checked by the caller) from parse to store in one call:
    ``parse_datagram`` into the (empty) batch and ``rx_batch`` of it, a full batch run before the
    rest is parsed, exactly the calls ``CanHardware._take_datagrams`` + ``_run`` make. ``res``
    (N_RES): ``res[X_*]`` the frames read, filtered and malformed, the error frames, the slots
    completed and the usable frames. Returns the batch frames run."""
    for i in range(N_RES):
        res[i] = 0
    d = dg[:n]
    scratch = res[0:5]
    bout = res[8:10]
    pos = 0
    ran = 0
    while True:
        nb = parse_datagram(d, pos, acc_ids, acc_mi, ext_of, fd_ok, pi, 0, cap, fmi, flen, fpi, fdata, scratch)
        res[X_READ] += scratch[R_READ]
        res[X_FILTERED] += scratch[R_FILTERED]
        res[X_BAD] += scratch[R_BAD]
        res[X_NERR] += scratch[R_NERR]
        if nb > 0:
            rx_batch(nb, fmi, flen, fpi, fdata, cycle, late, n_reads, mt, sig_i, sig_f, tgt_i, tgt_f, keep,
                     wire, st, off, fdest, idest, wire_acc, crc_table, bout)
            res[X_COMPLETED] += bout[0]
            res[X_USABLE] += bout[1]
            ran += nb
        if scratch[R_POS] < 0:
            return ran
        pos = scratch[R_POS]


@njit("i8(i8, i8, i8, i8, i8[:], i8[:], i8[:], i8[:], i8[:], b1[:], b1[:], i8[:], f8[:], f8[:], i8[:], i8[:], "
      "i8[:], i8[:], i8[:])", cache=True, nogil=True)
def rx_finish(got, need, cycle, n_reads, frames_hist, seen, slot_missing, drive_status, fault_code,
              drive_faulted, fault_nonzero, drive_fault, panel, panel_prev, edges, node_last, node_age,
              msg_last, unprotected_age):  # pragma: no cover - compiled
    """The end of ``CanHardware.collect`` in one call (its numpy expressions, element by element):
    the frames histogram, the slots missed by an incomplete cycle, the drives' fault flags, the
    panel's rising edges (``edges``: enable, disable, reset) and the node and frame ages.
    Returns 1 if the cycle is complete."""
    complete = got >= need
    frames_hist[min(got, frames_hist.shape[0] - 1)] += 1
    if not complete:
        for i in range(seen.shape[0]):
            if seen[i] != cycle:
                slot_missing[i] += 1
    for i in range(drive_status.shape[0]):
        drive_faulted[i] = drive_status[i] == fault_code[i] or (fault_nonzero[i] and drive_fault[i] != 0)
    for i in range(3):
        edges[i] = 1 if panel[i] > 0.5 and panel_prev[i] <= 0.5 else 0
    for i in range(panel.shape[0]):
        panel_prev[i] = panel[i]
    for i in range(node_last.shape[0]):
        node_age[i] = n_reads - node_last[i]
    for i in range(msg_last.shape[0]):
        unprotected_age[i] = n_reads - msg_last[i]
    return 1 if complete else 0
