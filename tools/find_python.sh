#!/usr/bin/env bash
# Print the path of a working CPython X.Y interpreter, or fail saying how to install one.
#
#   tools/find_python.sh 3.13
#
# Looks in this order: $PYTHON<XY> (e.g. PYTHON313=/opt/py/bin/python3.13), pythonX.Y on PATH
# (a pyenv shim on PATH only counts if it really runs that version), then the pyenv install
# folder (`pyenv root`, $PYENV_ROOT or ~/.pyenv)/versions/X.Y*/bin/pythonX.Y, newest first.
set -euo pipefail
want="${1:?usage: find_python.sh X.Y}"
var="PYTHON${want//./}"

works() {  # $1 runs and is CPython $want
    [ -n "$1" ] && [ -x "$1" ] || command -v "$1" >/dev/null 2>&1 || return 1
    "$1" -c "import sys; sys.exit(sys.version_info[:2] != tuple(map(int, '$want'.split('.'))))" \
        >/dev/null 2>&1
}

real() {  # the interpreter itself, not a shim in front of it
    "$1" -c "import sys; print(sys.executable)"
}

if [ -n "${!var:-}" ]; then
    if works "${!var}"; then real "${!var}"; exit 0; fi
    echo "find_python: $var=${!var} is not a working Python $want" >&2
    exit 1
fi

if works "python$want"; then real "python$want"; exit 0; fi

roots=()
for root in "$(pyenv root 2>/dev/null || true)" "${PYENV_ROOT:-}" "$HOME/.pyenv"; do
    [ -n "$root" ] && [[ " ${roots[*]:-} " != *" $root "* ]] && roots+=("$root")
done
for root in "${roots[@]:-}"; do
    [ -n "$root" ] && [ -d "$root/versions" ] || continue
    for py in $(ls -d "$root"/versions/"$want"*/bin/python"$want" 2>/dev/null | sort -rV); do
        if works "$py"; then real "$py"; exit 0; fi
    done
done

cat >&2 <<MSG
find_python: no Python $want found (looked at \$$var, python$want on PATH, and
  pyenv's versions/$want*/bin/python$want under: ${roots[*]:-no pyenv}).
  Install it, e.g. \`pyenv install $want\` (then nothing else to do: it is found there),
  or point the build at one: make test $var=/path/to/python$want
  (Blender 4.2-5.0 run Python 3.11, Blender 5.1-5.3 run Python 3.13; the tests need both.)
MSG
exit 1
