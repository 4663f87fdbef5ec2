#!/usr/bin/env bash
# Prepare, on this machine, what the GPU check (benchmarks/gpu_check.sh) installs on the device machine:
# that machine has PyTorch with CUDA, numpy, scipy, pandas, matplotlib, rich and the like, but no internet,
# no gymnasium, MuJoCo, dm_control or Stable-Baselines3. This downloads them as wheels for its Python into
# .whl/ (git-ignored) and builds our three distributions beside them.
#
#     bash benchmarks/gpu_wheels.sh            # wheels for the device's Python 3.12
#     PYVER=3.11 bash benchmarks/gpu_wheels.sh # for this machine's Python (to try gpu_check.sh here on CPU)
#
# The device tool carries at most 64 MiB of working tree; dm_control's wheel alone is 56 MB, nearly all of it
# assets of the locomotion and soccer tasks and the dog domain, which the benchmark's dmc/cheetah-run never
# loads. The wheel is repacked without them (and without its tests and Blender exporter); what stays is the
# suite, composer, mjcf and the rest of its Python code.
set -euo pipefail
cd "$(dirname "$0")/.."
PYVER="${PYVER:-3.12}"
DEST=.whl
rm -rf "$DEST" && mkdir -p "$DEST"

# The repo's own pins (constraints.txt; SB3's in agents/pyproject.toml's `bench` extra) where the device has
# no copy of its own; their small needs that the repo does not pin are named here. numpy stays the device's
# (its scipy, pandas and matplotlib are built against it), the pinned one goes apart (below).
pin() {  # NAME -> NAME==VERSION as pinned in constraints.txt; fails if it is not pinned there
  local version
  version=$(sed -n "s/^$1==\([^ #]*\).*/\1/p" constraints.txt)
  [ -n "$version" ] || { echo "gpu_wheels: $1 is not pinned in constraints.txt" >&2; return 1; }
  echo "$1==$version"
}
SB3=$(grep -o 'stable-baselines3==[^"]*' agents/pyproject.toml)
PKGS=("$(pin gymnasium)" "$(pin mujoco)" "$(pin dm-control)" "$(pin shimmy)" "$SB3"
  farama-notifications==0.0.6 glfw==2.11.1 pyopengl==3.1.10 dm-env==2.0 dm-tree==0.1.10 labmaze==1.0.6)
PLATFORMS=()
for p in manylinux_2_28_x86_64 manylinux_2_27_x86_64 manylinux_2_24_x86_64 manylinux_2_17_x86_64 \
  manylinux2014_x86_64 manylinux1_x86_64; do
  PLATFORMS+=(--platform "$p")
done
python3 -m pip download -q --no-deps --only-binary=:all: --python-version "$PYVER" --implementation cp \
  "${PLATFORMS[@]}" -d "$DEST" "${PKGS[@]}"

# dm_control without the assets the benchmark never loads.
python3 - "$DEST" <<'EOF'
import pathlib, sys, zipfile
dest = pathlib.Path(sys.argv[1])
(src,) = dest.glob("dm_control-*.whl")
drop = ("dm_control/locomotion/walkers/assets/", "dm_control/locomotion/soccer/assets/",
        "dm_control/suite/dog_assets/", "dm_control/mujoco/testing/assets/", "dm_control/blender/",
        "dm_control/suite/all_domains.png", "dm_control/mjcf/test_assets/")
tmp = src.with_suffix(".tmp")
with zipfile.ZipFile(src) as zin, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zout:
    for item in zin.infolist():
        if not item.filename.startswith(drop):
            zout.writestr(item, zin.read(item.filename))
tmp.replace(src)
print(f"dm_control repacked: {src.stat().st_size / 2**20:.1f} MiB")
EOF

# The pinned numpy (<2.4, constraints.txt), apart: gpu_check.sh installs it only if the
# stack fails its smoke check on the device's own numpy (2.5 there in 2026-11; this machine's Python 3.11
# cannot install numpy 2.5, so that pairing is untried here).
mkdir -p "$DEST/numpy"
python3 -m pip download -q --no-deps --only-binary=:all: --python-version "$PYVER" --implementation cp \
  "${PLATFORMS[@]}" -d "$DEST/numpy" "$(pin numpy)"

# Ours: pure Python, built here.
python3 -m pip wheel -q --no-deps -w "$DEST" . ./agents ./tasks
total=$(du -cb "$DEST"/*.whl "$DEST"/numpy/*.whl | tail -1 | cut -f1)
echo "gpu_wheels: $(ls "$DEST"/*.whl "$DEST"/numpy/*.whl | wc -l) wheels, $((total / 1024 / 1024)) MiB in $DEST"
if [ "$total" -gt $((60 * 1024 * 1024)) ]; then
  echo "gpu_wheels: over what the device tool carries (64 MiB with the tree)" >&2
  exit 1
fi
