#!/usr/bin/env bash
# Screenshot of the native Rerun viewer (rerun-sdk 0.41) on a headless box, CPU only.
# Install: apt-get install -y xvfb x11-apps imagemagick mesa-vulkan-drivers libgl1-mesa-dri libegl1
# Usage: docs/screenshot.sh FILE.rrd OUT.png [DISPLAY_NUM] [WAIT_SECONDS]
#
# Key trick: start Xvfb with "-extension Composite". With Composite on, the
# viewer (eframe requests a transparent window) gets a 32-bit ARGB visual, and
# lavapipe's software Vulkan swapchain presents into it as all-black when
# captured. Without Composite, the window is 24-bit and captures fine.
set -euo pipefail
RRD=$(realpath "$1"); OUT=$2; DNUM=${3:-102}; WAIT=${4:-30}
PY=${PYTHON:-.venv/bin/python}   # a Python with rerun-sdk (the project venv)

Xvfb ":$DNUM" -screen 0 1600x1000x24 -extension Composite +extension GLX +extension RANDR \
     -ac -nolisten tcp >/tmp/xvfb$DNUM.log 2>&1 &
XPID=$!
sleep 2

mkdir -p /tmp/xdg && chmod 700 /tmp/xdg
export DISPLAY=":$DNUM" CI=1 XDG_RUNTIME_DIR=/tmp/xdg RUST_LOG=info WINIT_UNIX_BACKEND=x11 \
       WGPU_BACKEND=vulkan VK_ICD_FILENAMES=/usr/share/vulkan/icd.d/lvp_icd.x86_64.json
setsid "$PY" -m rerun "$RRD" >/tmp/rerun_viewer$DNUM.log 2>&1 &
VPID=$!   # setsid -> the python wrapper and its rerun child share process group $VPID

sleep "$WAIT"
import -window root "$OUT"

kill -- "-$VPID" 2>/dev/null || true
sleep 1
kill "$XPID" 2>/dev/null || true
identify "$OUT"
