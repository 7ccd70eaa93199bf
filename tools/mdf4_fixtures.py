#!/usr/bin/env python3
"""Writes the MDF4 fixtures of tests/mdf4_fixtures.rs with asammdf, an implementation independent
of checkup's reader, and the values checkup must read from them.

    python3 -m pip install --user asammdf     # 8.x
    python3 tools/mdf4_fixtures.py            # writes tests/data/mdf4/

Files (the same three channel groups in each):
  multirate.mf4           uncompressed DT blocks
  multirate_deflate.mf4   DZ blocks, deflate
  multirate_transposed.mf4  DZ blocks, transposed deflate
Groups: `fast` at 100 Hz (float64, float32, big-endian float64, int16 LE with a linear
conversion, int16 BE with a rational one, uint32 BE with an algebraic one, a float64 with
invalidation bits), `gps` at 10 Hz (uint16 through an interpolated table, uint8 through a table
without interpolation, an uint8 without conversion, a float64 `speed` whose name the fast group
also has), `battery` at 1 Hz (float64, a float32 through a range table).

unsorted.mf4 is written by hand here (asammdf writes sorted files only): one data group with
1-byte record ids holding two channel groups' records interleaved in time order, `fast` (100 Hz,
int16 through a linear conversion) and `slow` (20 Hz, uint8 with an invalidation byte); its
expected values are what asammdf reads from it (unsorted_expected in expected.json).

expected.json holds, per channel under checkup's name, the time stamps and physical values as
asammdf reads them back (null where the invalidation bit is set), and the grid checkup's
resampler must produce at 100 Hz, computed here with numpy from asammdf's values:
  span  = [max of the channels' first valid times, min of their last valid times]
  t_k   = start + k / rate, k = 0 ..= floor((end - start) * rate + 1e-9)
  linear: numpy.interp over the valid samples; hold: the last valid sample at or before t_k.
"""

import json
import os
import sys

import numpy as np
from asammdf import MDF, Signal

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "data", "mdf4")
RATE = 100.0

# checkup name -> (group, name in the file, interpolation checkup picks by default)
CHANNELS = {
    "fast.speed": ("fast", "speed", "linear"),
    "accel": ("fast", "accel", "linear"),
    "be_float": ("fast", "be_float", "linear"),
    "counts_linear": ("fast", "counts_linear", "linear"),
    "temp_rational": ("fast", "temp_rational", "linear"),
    "raw_algebraic": ("fast", "raw_algebraic", "linear"),
    "with_invalid": ("fast", "with_invalid", "linear"),
    "lat_table": ("gps", "lat_table", "linear"),
    "fix_state": ("gps", "fix_state", "hold"),
    "gear": ("gps", "gear", "hold"),
    "gps.speed": ("gps", "speed", "linear"),
    "voltage": ("battery", "voltage", "linear"),
    "mode": ("battery", "mode", "hold"),
}
GROUPS = ["fast", "gps", "battery"]


def signals():
    fast_t = 0.003 + np.arange(500) * 0.01
    gps_t = 0.05 + np.arange(50) * 0.1
    bat_t = np.arange(6) * 1.0
    i = np.arange(500)
    invalid = (i % 7) == 3
    fast = [
        Signal(np.sin(fast_t * 2.0), fast_t, name="speed", unit="m/s"),
        Signal((np.cos(fast_t) * 3.0).astype("<f4"), fast_t, name="accel", unit="m/s^2"),
        Signal((fast_t * -1.5 + 2.0).astype(">f8"), fast_t, name="be_float", unit="-"),
        Signal(((i * 37) % 2000 - 1000).astype("<i2"), fast_t, name="counts_linear", unit="rpm",
               conversion={"a": 0.25, "b": -3.0}),
        Signal(((i * 13) % 500 - 250).astype(">i2"), fast_t, name="temp_rational", unit="degC",
               conversion={"P1": 0.0, "P2": 2.0, "P3": 1.0, "P4": 0.0, "P5": 0.0, "P6": 4.0}),
        Signal(((i * 101) % 70000).astype(">u4"), fast_t, name="raw_algebraic", unit="kPa",
               conversion={"formula": "X * 0.5 + 3"}),
        Signal(np.sqrt(fast_t), fast_t, name="with_invalid", unit="V", invalidation_bits=invalid),
    ]
    k = np.arange(50)
    gps = [
        Signal(((k * 911) % 4000).astype("<u2"), gps_t, name="lat_table", unit="m/s",
               conversion={"raw_0": 0, "phys_0": -2.0, "raw_1": 1000, "phys_1": 0.0,
                           "raw_2": 4000, "phys_2": 6.0, "interpolation": True}),
        Signal((k % 4).astype("<u1"), gps_t, name="fix_state", unit="",
               conversion={"raw_0": 0, "phys_0": 0.0, "raw_1": 1, "phys_1": 2.0,
                           "raw_2": 2, "phys_2": 3.0, "raw_3": 3, "phys_3": 5.0}),
        Signal((k // 10).astype("<u1"), gps_t, name="gear", unit=""),
        Signal(np.cos(gps_t) * 4.0, gps_t, name="speed", unit="m/s"),
    ]
    battery = [
        Signal(48.0 - bat_t * 0.1, bat_t, name="voltage", unit="V"),
        # Float raw values: asammdf 8.8 maps integer raw values of a range table wrongly (values
        # inside a range get the default, 40 gets the last range's value); its float path is right.
        Signal(np.array([0, 5, 12, 25, 3, 40], dtype="<f4"), bat_t, name="mode", unit="",
               conversion={"lower_0": 0, "upper_0": 9, "phys_0": 1.0, "lower_1": 10, "upper_1": 29,
                           "phys_1": 2.0, "default": -1.0}),
    ]
    return {"fast": fast, "gps": gps, "battery": battery}


def write(path, compression):
    mdf = MDF(version="4.10")
    for g, sigs in signals().items():
        mdf.append(sigs, acq_name=g, comment=f"{g} group")
    mdf.save(path, overwrite=True, compression=compression)
    mdf.close()


def read_back(path):
    """Physical values as asammdf reads them: name -> (time, values with NaN where invalid)."""
    out = {}
    with MDF(path) as mdf:
        for name, (group, file_name, _) in CHANNELS.items():
            sig = mdf.get(file_name, group=GROUPS.index(group), ignore_invalidation_bits=True)
            v = np.asarray(sig.samples, dtype=np.float64)
            if sig.invalidation_bits is not None:
                v = np.where(np.asarray(sig.invalidation_bits), np.nan, v)
            out[name] = (np.asarray(sig.timestamps, dtype=np.float64), v)
    return out


def grid(values):
    valid = {n: (t[~np.isnan(v)], v[~np.isnan(v)]) for n, (t, v) in values.items()}
    start = max(t[0] for t, _ in valid.values())
    end = min(t[-1] for t, _ in valid.values())
    n = int(np.floor((end - start) * RATE + 1e-9)) + 1
    t = start + np.arange(n) / RATE
    cols = {}
    for name, (vt, vv) in valid.items():
        if CHANNELS[name][2] == "linear":
            cols[name] = np.interp(t, vt, vv)
        else:
            cols[name] = vv[np.searchsorted(vt, t, side="right") - 1]
    return t, cols


def block(kind, links, data):
    import struct
    body = struct.pack("<4s4xQQ", b"##" + kind, 24 + 8 * len(links) + len(data), len(links))
    body += b"".join(struct.pack("<Q", link) for link in links) + data
    return body + b"\0" * (-len(body) % 8)


def write_unsorted(path):
    """An unsorted MDF 4.10 file laid out block by block (offsets fixed up as blocks are placed)."""
    import struct
    out = bytearray(b"MDF     4.10    tools   " + b"\0" * 4 + struct.pack("<H", 410) + b"\0" * 34)
    def place(b):
        at = len(out)
        out.extend(b)
        return at
    def text(s):
        return place(block(b"TX", [], s.encode() + b"\0"))
    hd = place(block(b"HD", [0] * 6, b"\0" * 32))
    def cn(name, unit, cn_type, sync, dtype, byte, bits, flags=0, inval_pos=0, cc=0):
        data = struct.pack("<BBBBIIIIBBH6d", cn_type, sync, dtype, 0, byte, bits, flags, inval_pos, 0, 0, 0, *[0.0] * 6)
        return block(b"CN", [0, 0, text(name), 0, cc, 0, text(unit), 0], data)
    cc = place(block(b"CC", [0, 0, 0, 0], struct.pack("<BBHHHdd", 1, 0, 0, 0, 2, 0.0, 0.0) + struct.pack("<2d", -1.0, 0.5)))
    # fast: time f64 at 0, int16 at 8 (10 bytes); slow: time f64 at 0, uint8 at 8, 1 invalidation byte.
    f_val = place(cn("pressure", "bar", 0, 0, 2, 8, 16, cc=cc))
    f_time = place(cn("t", "s", 2, 1, 4, 0, 64))
    s_val = place(cn("state", "", 0, 0, 0, 8, 8, flags=2, inval_pos=0))
    s_time = place(cn("t", "s", 2, 1, 4, 0, 64))
    for a, b in [(f_time, f_val), (s_time, s_val)]:
        struct.pack_into("<Q", out, a + 24, b)
    fast_t = [i * 0.01 for i in range(20)]
    slow_t = [0.005 + i * 0.05 for i in range(4)]
    recs = [(t, 1, struct.pack("<dh", t, i * 7 - 40)) for i, t in enumerate(fast_t)]
    recs += [(t, 2, struct.pack("<dBB", t, 10 + i, 1 if i == 2 else 0)) for i, t in enumerate(slow_t)]
    recs.sort()
    dt = place(block(b"DT", [], b"".join(struct.pack("<B", rid) + r for _, rid, r in recs)))
    cg_slow = place(block(b"CG", [0, s_time, text("slow"), 0, 0, 0], struct.pack("<QQHH4xII", 2, 4, 0, 0, 9, 1)))
    cg_fast = place(block(b"CG", [cg_slow, f_time, text("fast"), 0, 0, 0], struct.pack("<QQHH4xII", 1, 20, 0, 0, 10, 0)))
    dg = place(block(b"DG", [0, cg_fast, dt, 0], struct.pack("<B7x", 1)))
    struct.pack_into("<Q", out, hd + 24, dg)
    with open(path, "wb") as f:
        f.write(out)


def read_unsorted(path):
    out = {}
    with MDF(path) as mdf:
        for name, group in [("pressure", 0), ("state", 1)]:
            sig = mdf.get(name, group=group, ignore_invalidation_bits=True)
            v = np.asarray(sig.samples, dtype=np.float64)
            if sig.invalidation_bits is not None:
                v = np.where(np.asarray(sig.invalidation_bits), np.nan, v)
            out[name] = {"time": np.asarray(sig.timestamps, dtype=np.float64).tolist(), "values": nulls(v)}
    return out


def nulls(a):
    return [None if np.isnan(x) else float(x) for x in a]


def main():
    os.makedirs(OUT, exist_ok=True)
    files = {"multirate.mf4": 0, "multirate_deflate.mf4": 1, "multirate_transposed.mf4": 2}
    for name, compression in files.items():
        write(os.path.join(OUT, name), compression)
    values = read_back(os.path.join(OUT, "multirate.mf4"))
    for name in files:
        other = read_back(os.path.join(OUT, name))
        for ch, (t, v) in values.items():
            assert np.array_equal(t, other[ch][0]) and np.array_equal(v, other[ch][1], equal_nan=True), (name, ch)
    t, cols = grid(values)
    write_unsorted(os.path.join(OUT, "unsorted.mf4"))
    unsorted = read_unsorted(os.path.join(OUT, "unsorted.mf4"))
    assert unsorted["state"]["values"][2] is None and len(unsorted["pressure"]["time"]) == 20, unsorted
    expected = {
        "asammdf": __import__("asammdf").__version__,
        "files": list(files),
        "channels": {
            n: {"time": values[n][0].tolist(), "values": nulls(values[n][1]), "interpolation": CHANNELS[n][2]}
            for n in CHANNELS
        },
        "unsorted_expected": unsorted,
        "grid": {"rate_hz": RATE, "time": t.tolist(), "values": {n: cols[n].tolist() for n in CHANNELS}},
    }
    with open(os.path.join(OUT, "expected.json"), "w") as f:
        json.dump(expected, f, indent=None, separators=(",", ":"))
        f.write("\n")
    sizes = {n: os.path.getsize(os.path.join(OUT, n)) for n in list(files) + ["unsorted.mf4", "expected.json"]}
    print(json.dumps(sizes), file=sys.stderr)


if __name__ == "__main__":
    main()
