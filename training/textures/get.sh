#!/usr/bin/env bash
# Build the library of real photographs that the synthetic generator can use as textures
# (SyntheticConfig.image_folder, or data.synthetic.image_folder in a training config).
#
# Sources: Debian's wallpaper and background packages (downloaded with apt-get download and
# unpacked with dpkg -x: nothing is installed) and scikit-image's sample photographs. curate.py keeps
# the photographs among them (a list made by looking at every image), drops duplicate resolutions,
# and writes OUT/manifest.csv with each image's package, version, path and licence.
#
# Usage: training/textures/get.sh [OUT]      (default OUT: training/textures/library; not committed)
# Needs: apt-get and dpkg (Debian/Ubuntu), network access to the Debian mirror, and a Python with
# opencv and scikit-image (PYTHON, default .venv/bin/python, else python3).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
out="${1:-$here/library}"
python="${PYTHON:-}"
if [[ -z "$python" ]]; then
    if [[ -x "$here/../../.venv/bin/python" ]]; then python="$here/../../.venv/bin/python"; else python=python3; fi
fi
packages=(mate-backgrounds plasma-workspace-wallpapers gnome-backgrounds ukui-wallpapers lomiri-wallpapers
          sway-backgrounds)

work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
if [[ "${NEUFLOW_SKIP_APT_UPDATE:-0}" != 1 ]]; then
    apt-get update -qq || echo "apt-get update failed; trying the package lists already here" >&2
fi
(cd "$work" && apt-get download -q "${packages[@]}")
mkdir -p "$work/extracted"
for deb in "$work"/*.deb; do
    name="$(dpkg-deb -f "$deb" Package)_$(dpkg-deb -f "$deb" Version)"
    dpkg -x "$deb" "$work/extracted/$name"
done
"$python" "$here/curate.py" --extracted "$work/extracted" --out "$out"
