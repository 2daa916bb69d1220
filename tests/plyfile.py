"""A reader of the binary PLY files ccjax writes, independent of ccjax's own PLY code."""

import numpy as np


def read_ply(path):
    """{element: {property: array}} of a binary little-endian PLY with triangle faces (the
    files ccjax writes), parsed here independently of ccjax's writer and readers."""
    head, body = open(path, "rb").read().split(b"end_header\n", 1)
    lines = head.decode("ascii").splitlines()
    assert lines[:2] == ["ply", "format binary_little_endian 1.0"], lines[:2]
    elements = []
    for line in lines[2:]:
        w = line.split()
        if w[0] == "element":
            elements.append((w[1], int(w[2]), []))
        elif w[0] == "property":
            elements[-1][2].append(w[1:])
    types = {"double": "<f8", "float": "<f4", "int": "<i4", "uchar": "u1"}
    out, off = {}, 0
    for name, n, props in elements:
        if props[0][0] == "list":
            assert props[0][1:] == ["uchar", "int", "vertex_indices"]
            dt = np.dtype([("n", "u1"), ("i", "<i4", (3,))])
            rec = np.frombuffer(body, dt, n, off)
            assert np.all(rec["n"] == 3)
            out[name] = {"vertex_indices": rec["i"]}
        else:
            dt = np.dtype([(q[1], types[q[0]]) for q in props])
            rec = np.frombuffer(body, dt, n, off)
            out[name] = {q[1]: rec[q[1]] for q in props}
        off += n * dt.itemsize
    assert off == len(body)
    return out
