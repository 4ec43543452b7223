#!/usr/bin/env bash
# Create a venv from scratch and install pinned requirements into it; the Makefile's venv rule.
#
#   tools/make_venv.sh VENV X.Y REQUIREMENTS
#
# VENV is removed first (a symlink is replaced, its target left alone). The Python X.Y is
# found by tools/find_python.sh. When pip fails and a `bpy==V` pin of REQUIREMENTS is no longer
# on the package index (bpy removes versions outside the LTS window over time), this says so and
# fails: a Blender version of the test matrix is never skipped quietly.
set -euo pipefail
venv="${1:?usage: make_venv.sh VENV X.Y REQUIREMENTS}"
version="${2:?usage: make_venv.sh VENV X.Y REQUIREMENTS}"
req="${3:?usage: make_venv.sh VENV X.Y REQUIREMENTS}"
here="$(cd "$(dirname "$0")" && pwd)"

python="$("$here/find_python.sh" "$version")"
start=$SECONDS
echo "make_venv: $venv <- $req (Python $version: $python)"
rm -rf "$venv"
"$python" -m venv "$venv"
pip=("$venv/bin/python" -m pip --disable-pip-version-check)
if ! "${pip[@]}" install -q -r "$req"; then
    bpy_pin="$(sed -n 's/^[[:space:]]*bpy[[:space:]]*==[[:space:]]*\([^[:space:];#]*\).*/\1/p' "$req")"
    if [ -n "$bpy_pin" ]; then
        listed="$("${pip[@]}" index versions bpy 2>/dev/null | sed -n 's/^Available versions: //p')"
        if [ -n "$listed" ] && [[ ", $listed, " != *", $bpy_pin, "* ]]; then
            cat >&2 <<MSG

make_venv: FAILED: bpy==$bpy_pin (pinned in $req) is no longer on the package index.
  bpy removes Blender versions outside their support window over time. Versions offered
  for Python $version now: $listed
  Pin the newest one of the same Blender series in $req (and the README's table).
MSG
            exit 1
        fi
    fi
    echo "make_venv: FAILED: pip could not install $req into $venv (see above)" >&2
    exit 1
fi
echo "make_venv: $venv ready in $((SECONDS - start)) s"
