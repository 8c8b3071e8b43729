#!/usr/bin/env python3
"""Writes the malformed PCD and E57 files of the corpus (../bad/cloud-*), each listed with
its expected error in ../bad/EXPECTED.txt. The E57 ones are damaged copies of
gear-two-scans.e57 (made by make_e57.py). Run from this directory."""
import struct

BAD = "../bad/"

def w(name, data):
    if isinstance(data, str):
        data = data.encode()
    open(BAD + name, "wb").write(data)

def header(fields="x y z", size="4 4 4", type_="F F F", count="1 1 1", width=3, points=None, data="ascii"):
    points = width if points is None else points
    return (f"# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {fields}\nSIZE {size}\n"
            f"TYPE {type_}\nCOUNT {count}\nWIDTH {width}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\n"
            f"POINTS {points}\nDATA {data}\n")

rows = "1 2 3\n4 5 6\n7 8 9\n"
# --- PCD (the header is 11 lines; data starts on line 12) ---
w("cloud-empty.pcd", b"")
w("cloud-not_pcd.pcd", "hello world\n1 2 3\n")
w("cloud-no_data_line.pcd", header().rsplit("DATA", 1)[0])
w("cloud-size_count.pcd", header(size="4 4"))
w("cloud-missing_z.pcd", header(fields="x y", size="4 4", type_="F F", count="1 1") + "1 2\n3 4\n5 6\n")
w("cloud-bad_type.pcd", header(type_="F F X"))
w("cloud-points_vs_width.pcd", header(points=4) + rows)
w("cloud-huge_points_ascii.pcd", header(width=10**12) + rows)
h = header(width=10**12, data="binary").encode()
w("cloud-huge_points_binary.pcd", h + struct.pack("<9f", *range(9)))
h = header(width=5, data="binary").encode()
w("cloud-truncated_binary.pcd", h + struct.pack("<9f", *range(9)) + b"\x00\x00")
long_rows = "".join(f"{i}.000000001 {i}.000000002 {i}.000000003\n" for i in range(3))
w("cloud-truncated_ascii.pcd", header(width=5) + long_rows)
w("cloud-non_numeric.pcd", header() + "1 2 3\n4 five 6\n7 8 9\n")
w("cloud-field_count.pcd", header() + "1 2 3\n4 5 6 7\n7 8 9\n")
w("cloud-inf.pcd", header() + "1 2 3\n4 5 6\n7 inf 9\n")
w("cloud-all_nan.pcd", header() + "nan nan nan\nnan nan nan\nnan nan nan\n")
w("cloud-compressed.pcd", header(data="binary_compressed") + "\x00" * 64)
# --- E57 ---
good = open("gear-two-scans.e57", "rb").read()
w("cloud-empty.e57", b"")
w("cloud-not_e57.e57", "this is a text file, not an E57 scan, padded to 48+ bytes\n")
w("cloud-short_header.e57", good[:20])
w("cloud-truncated.e57", good[:40000])
big = bytearray(good)
big[32:40] = struct.pack("<Q", 10**15)  # XML length far beyond the file
w("cloud-xml_claim.e57", bytes(big))
crc = bytearray(good)
crc[5000] ^= 0xFF  # one byte of a data page: its CRC no longer matches
w("cloud-bad_checksum.e57", bytes(crc))
