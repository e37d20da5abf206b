#!/usr/bin/env bash
# `make lock`: resolves requirements.lock from pyproject.toml, every extra included, plus the build
# system's requirements and pip (`make setup` installs vservo without build isolation): exact versions
# with hashes, one universal resolution (uv) for every platform, one version of each package for every
# Python. Then it records, in the lock's header, which CPython versions and Linux architectures have a
# wheel of every locked package: the interpreters `make setup` accepts (scripts/setup-venv.sh).
# Versions already locked are kept while pyproject.toml allows them; UPGRADE=1 takes the newest allowed.
# Usage: scripts/lock.sh PYTHON [UPGRADE]   (PYTHON: the interpreter that gets uv, e.g. .venv/bin/python)
set -euo pipefail
py=$1
upgrade=${2:-}
lock=requirements.lock
uv_version=0.13.8
pythons=(3.11 3.12 3.13 3.14)
arches=(x86_64 aarch64)
glibc=2_28 # manylinux_2_28: glibc 2.28 or later

"$py" -m pip install --quiet --disable-pip-version-check "uv==$uv_version"
uv="$(dirname "$py")/uv"
build_requires=$("$py" -c 'import tomllib; print("\n".join(tomllib.load(open("pyproject.toml", "rb"))["build-system"]["requires"]))')
printf '%s\npip\n' "$build_requires" | "$uv" pip compile pyproject.toml - --all-extras --universal \
    --fork-strategy fewest --python-version "${pythons[0]}" --generate-hashes ${upgrade:+--upgrade} \
    --custom-compile-command 'make lock' --quiet --output-file "$lock"

covered=() missing=()
for arch in "${arches[@]}"; do
    for v in "${pythons[@]}"; do
        if out=$("$uv" pip compile "$lock" --no-deps --only-binary :all: --python-version "$v" \
                 --python-platform "$arch-manylinux_$glibc" --quiet --output-file /dev/null 2>&1); then
            covered+=("$v/$arch")
        else
            pkg=$(grep -o 'Because [^ ]* has no usable wheels' <<<"$out" | head -1 | cut -d' ' -f2)
            missing+=("$v/$arch=${pkg:-unresolvable}")
        fi
    done
done
[ ${#covered[@]} -gt 0 ] || { echo "vservo: error: no Python and platform has a wheel of every locked package" >&2; exit 1; }

body=$(cat "$lock")
{
    echo "# vservo's locked install: \`make setup\` installs exactly these versions (pip --require-hashes),"
    echo "# \`make lock\` refreshes this file (scripts/lock.sh). pip, setuptools and wheel are the build system's."
    echo "# A wheel of every package exists for (Python/arch, Linux manylinux_$glibc: glibc ${glibc/_/.} or later):"
    echo "# vservo-lock-covers: ${covered[*]}"
    echo "# Not covered, with the first package that has no wheel there:"
    echo "# vservo-lock-missing: ${missing[*]}"
    echo "$body"
} >"$lock"
echo "requirements.lock: wheels for ${covered[*]}; not for ${missing[*]}" >&2
