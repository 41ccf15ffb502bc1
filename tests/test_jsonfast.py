"""The compiled JSON/MCAP record encoder against json.loads."""

import json

import numpy as np

from cpsmc.io import jsonfast


def test_encoded_payloads_parse_back_to_the_values(rng):
    vals = rng.normal(size=(3000, 4)) * 10.0 ** rng.integers(-300, 300, (3000, 4))
    specials = [[0.0, -0.0, np.nan, np.inf], [9.99999999999e5, 5e-324, -1.0, -np.inf],
                [0.1, 1.0, 10.0, 123456789012.0]]
    vals = np.concatenate([vals, specials])
    names = ["a", "bb", "c_d", "t"]
    keys, key_offsets = jsonfast.key_table(names)
    buf = np.empty(len(vals) * jsonfast.max_record_bytes(names), np.uint8)
    offsets = np.empty(len(vals), np.int64)
    n = jsonfast.encode_records(vals, keys, key_offsets, np.arange(len(vals)), 3, 7, buf, offsets)
    blob = buf[:n].tobytes()
    ends = list(offsets[1:]) + [n]
    for i, (start, end) in enumerate(zip(offsets, ends)):
        assert blob[start] == 5  # MCAP Message opcode
        assert int.from_bytes(blob[start + 1:start + 9], "little") == end - start - 9
        assert int.from_bytes(blob[start + 9:start + 11], "little") == 3
        assert int.from_bytes(blob[start + 11:start + 15], "little") == 7 + i
        payload = json.loads(blob[start + 31:end])
        for j, name in enumerate(names):
            v = vals[i, j]
            if not np.isfinite(v):
                assert payload[name] is None
            elif abs(v) < 1e-307:  # subnormals: only their order of magnitude matters in a log
                assert abs(payload[name]) < 1e-306
            else:
                # 10 significant digits
                assert abs(payload[name] - v) <= 1e-9 * abs(v), (v, payload[name])
