#!/usr/bin/env bash
# Installs what fpmem's DeepMind-Control domains need, from PyPI only, into the git-ignored
# folder .mujoco/ of this checkout (idempotent; a second run does nothing):
#
#   .mujoco/lib/libmujoco.so.3.17.0  (+ libmujoco.so link)  from the wheel mujoco==3.17.0
#   .mujoco/dm_control/suite/*.xml, common/*.xml               from the wheel dm-control==1.0.50
#
# Only those files are taken out of the wheels; nothing is installed into any Python
# environment and nothing is committed. The Cargo build finds the library through
# .cargo/config.toml (MUJOCO_DYNAMIC_LINK_DIR) and bakes an rpath to it (build.rs), so after this
# script `cargo build --features mujoco` and the binaries work with no variables set.
#
# Usage: bash scripts/setup-mujoco.sh        (or `source` it: it then also exports
#        MUJOCO_DYNAMIC_LINK_DIR and LD_LIBRARY_PATH for tools outside Cargo)
# Needs: python3 with pip, and network access to PyPI (the first time only).

fpmem_setup_mujoco() {
  local root dest wheels py
  root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
  dest="$root/.mujoco"
  py="${PYTHON:-python3}"
  mkdir -p "$dest/lib" || return 1

  if [ ! -f "$dest/lib/libmujoco.so.3.17.0" ] || [ ! -f "$dest/dm_control/suite/walker.xml" ]; then
    wheels="$(mktemp -d)" || return 1
    echo "setup-mujoco: downloading mujoco==3.17.0 and dm-control==1.0.50 wheels from PyPI" >&2
    if ! "$py" -m pip download --quiet --no-deps --only-binary=:all: \
          --python-version 3.11 --implementation cp \
          --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 \
          -d "$wheels" mujoco==3.17.0 dm-control==1.0.50; then
      echo "setup-mujoco: pip download failed (is PyPI reachable? is pip installed?)" >&2
      rm -rf "$wheels"
      return 1
    fi
    # A wheel is a zip file: take out only the shared library and the suite's MJCF files.
    if ! "$py" - "$wheels" "$dest" <<'EOF'
import glob, os, sys, zipfile
wheels, dest = sys.argv[1], sys.argv[2]
def extract(pattern, want, strip):
    (whl,) = glob.glob(os.path.join(wheels, pattern))
    n = 0
    with zipfile.ZipFile(whl) as z:
        for name in z.namelist():
            if want(name):
                rel = name[len(strip):] if strip else name
                out = os.path.join(dest, rel)
                os.makedirs(os.path.dirname(out), exist_ok=True)
                tmp = out + ".tmp"
                with z.open(name) as src, open(tmp, "wb") as dst:
                    dst.write(src.read())
                os.replace(tmp, out)
                n += 1
    return n
n = extract("mujoco-3.17.0-*.whl", lambda s: s == "mujoco/libmujoco.so.3.17.0", "mujoco/")
assert n == 1, "libmujoco.so.3.17.0 not found in the mujoco wheel"
os.replace(os.path.join(dest, "libmujoco.so.3.17.0"), os.path.join(dest, "lib", "libmujoco.so.3.17.0"))
n = extract("dm_control-1.0.50-*.whl",
            lambda s: s.startswith("dm_control/suite/") and s.endswith(".xml"), "")
assert n > 0, "no suite XML files found in the dm-control wheel"
print(f"setup-mujoco: extracted libmujoco.so.3.17.0 and {n} MJCF files into {dest}", file=sys.stderr)
EOF
    then
      rm -rf "$wheels"
      return 1
    fi
    rm -rf "$wheels"
  fi
  ln -sf libmujoco.so.3.17.0 "$dest/lib/libmujoco.so"

  export MUJOCO_DYNAMIC_LINK_DIR="$dest/lib"
  case ":${LD_LIBRARY_PATH:-}:" in
    *":$dest/lib:"*) ;;
    *) export LD_LIBRARY_PATH="$dest/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}" ;;
  esac
  return 0
}

if [[ "${BASH_SOURCE[0]}" == "$0" ]]; then
  fpmem_setup_mujoco || exit 1
else
  fpmem_setup_mujoco
fi
