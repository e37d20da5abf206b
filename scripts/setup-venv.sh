#!/usr/bin/env bash
# `make setup`'s interpreter: makes (or keeps) the virtual environment with a CPython that
# requirements.lock covers on this machine's architecture (its `vservo-lock-covers` header line, written
# by `make lock`). PYTHON if given, else the first of python3.<covered, newest first> and python3 whose
# version is covered; when none is, one line naming the fix and exit 1. A venv of another version is
# made anew (its stamp goes with it, so `make setup` reinstalls).
# Usage: scripts/setup-venv.sh VENV [PYTHON] [LOCK]   (LOCK: requirements.lock unless given)
set -euo pipefail
venv=$1
want=${2:-}
lock=${3:-requirements.lock}
arch=$(uname -m)

fail() { echo "vservo: error: $*" >&2; exit 1; }
version_of() { "$1" -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null; }

read -r -a covers <<<"$(sed -n 's/^# vservo-lock-covers: //p' "$lock")"
read -r -a missing <<<"$(sed -n 's/^# vservo-lock-missing: //p' "$lock")"
ok=()
for c in "${covers[@]}"; do [ "${c#*/}" = "$arch" ] && ok+=("${c%/*}"); done
mapfile -t ok < <(printf '%s\n' "${ok[@]}" | sort -t. -k1,1nr -k2,2nr | sed '/^$/d')
covered() { local v; for v in "${ok[@]}"; do [ "$v" = "$1" ] && return 0; done; return 1; }
why_not() { # why Python $1 is not covered here
    local m
    for m in "${missing[@]}"; do
        [ "${m%%=*}" = "$1/$arch" ] && { echo "${m#*=} has no wheel for CPython $1 on $arch"; return; }
    done
    echo "requirements.lock covers CPython ${ok[*]} only"
}

if [ ${#ok[@]} -eq 0 ]; then
    first=$(printf '%s\n' "${missing[@]}" | sed -n "s|^[0-9.]*/$arch=||p" | head -1)
    fail "requirements.lock covers no Python on Linux $arch (${first:-a package} has no wheel for it; covered: ${covers[*]})"
fi
newest=${ok[0]}
fix="install python$newest or run make setup PYTHON=/path/to/python$newest"

if [ -n "$want" ]; then
    command -v "$want" >/dev/null || fail "PYTHON=$want not found: $fix"
    v=$(version_of "$want") || fail "PYTHON=$want does not run ($("$want" -c '' 2>&1 | head -1)): $fix"
    covered "$v" || fail "PYTHON=$want is Python $v ($(why_not "$v")): $fix"
    chosen=$want
elif [ -x "$venv/bin/python" ] && covered "$(version_of "$venv/bin/python")"; then
    exit 0
else
    chosen=
    for c in "${ok[@]/#/python}" python3; do
        v=$(version_of "$c") && covered "$v" && { chosen=$c; break; }
    done
    if [ -z "$chosen" ]; then
        v3=$(version_of python3) && seen="python3 is $v3, and $(why_not "$v3")" || seen="no python3 either"
        names=$(printf ' or %s' "${ok[@]}")
        fail "no Python ${names# or } found ($seen): $fix"
    fi
fi

v=$(version_of "$chosen")
if [ -x "$venv/bin/python" ]; then
    old=$(version_of "$venv/bin/python") || old="broken"
    [ "$old" = "$v" ] && exit 0
    echo "vservo setup: $venv has Python $old; making it anew with $chosen (Python $v)" >&2
fi
bash "$(dirname "$0")/ensure-system-libs.sh" "$chosen"
"$chosen" -m venv --clear "$venv"
