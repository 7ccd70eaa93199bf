#!/usr/bin/env bash
# Screenshot an HTML report with headless Chromium and check the picture is not blank.
#
#   tools/report-screenshot.sh REPORT.html OUT.png [WIDTHxHEIGHT]   (default 1280x2000)
#
# Installs Debian's chromium (apt-get, non-interactive) when no chromium is on PATH. The
# browser runs with a fresh profile and every background network feature off, so it loads
# nothing but the (self-contained) report. Exits non-zero when the PNG is missing, not a PNG,
# or has fewer than 1 % non-white pixels.
set -euo pipefail

if [ $# -lt 2 ]; then
    echo "usage: $0 REPORT.html OUT.png [WIDTHxHEIGHT]" >&2
    exit 2
fi
html=$1
png=$2
size=${3:-1280x2000}
[ -f "$html" ] || { echo "$html: no such file" >&2; exit 2; }
html_abs=$(cd "$(dirname "$html")" && pwd)/$(basename "$html")
mkdir -p "$(dirname "$png")"
png=$(cd "$(dirname "$png")" && pwd)/$(basename "$png")

browser=""
for b in chromium chromium-browser; do
    if command -v "$b" >/dev/null 2>&1; then browser=$b; break; fi
done
if [ -z "$browser" ]; then
    echo "chromium not found: installing Debian's chromium" >&2
    start=$(date +%s)
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -q >/dev/null
    apt-get install -y -q --no-install-recommends chromium fonts-dejavu-core >/dev/null
    echo "chromium installed in $(( $(date +%s) - start )) s" >&2
    browser=chromium
fi

profile=$(mktemp -d)
trap 'rm -rf "$profile"' EXIT
rm -f "$png"
# Chromium prints harmless dbus/GPU noise on stderr; keep it out of the way unless it fails.
if ! "$browser" --headless --no-sandbox --disable-gpu --disable-quic --no-first-run \
    --disable-background-networking --disable-component-update --disable-sync \
    --hide-scrollbars --user-data-dir="$profile" --window-size="${size/x/,}" \
    --screenshot="$png" "file://$html_abs" >"$profile/log" 2>&1; then
    cat "$profile/log" >&2
    echo "chromium failed" >&2
    exit 1
fi
[ -s "$png" ] || { cat "$profile/log" >&2; echo "$png: no screenshot written" >&2; exit 1; }

# Count non-white pixels with the standard library only (PNG: zlib + per-row filters).
python3 - "$png" <<'PY'
import struct, sys, zlib

path = sys.argv[1]
data = open(path, "rb").read()
if data[:8] != b"\x89PNG\r\n\x1a\n":
    sys.exit(f"{path}: not a PNG")
pos, idat, w = 8, b"", 0
while pos < len(data):
    (n,) = struct.unpack(">I", data[pos:pos + 4])
    kind, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + n]
    if kind == b"IHDR":
        w, h, depth, color = struct.unpack(">IIBB", body[:10])
    elif kind == b"IDAT":
        idat += body
    pos += 12 + n
if depth != 8 or color not in (2, 6):
    sys.exit(f"{path}: unexpected PNG format (depth {depth}, colour type {color})")
bpp = 3 if color == 2 else 4
raw = zlib.decompress(idat)
stride = w * bpp
prev = bytearray(stride)
nonwhite, off = 0, 0
for _ in range(h):
    f, line = raw[off], bytearray(raw[off + 1:off + 1 + stride])
    off += 1 + stride
    for i in range(stride):
        a = line[i - bpp] if i >= bpp else 0
        b = prev[i]
        c = prev[i - bpp] if i >= bpp else 0
        if f == 1:
            line[i] = (line[i] + a) & 255
        elif f == 2:
            line[i] = (line[i] + b) & 255
        elif f == 3:
            line[i] = (line[i] + (a + b) // 2) & 255
        elif f == 4:
            p = a + b - c
            pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
            line[i] = (line[i] + (a if pa <= pb and pa <= pc else b if pb <= pc else c)) & 255
    for i in range(0, stride, bpp):
        if line[i] < 245 or line[i + 1] < 245 or line[i + 2] < 245:
            nonwhite += 1
    prev = line
share = nonwhite / (w * h)
print(f"{path}: {w}x{h}, {share:.1%} non-white pixels")
if share < 0.01:
    sys.exit(f"{path}: looks blank")
PY
