#!/usr/bin/env bash
# Install hwdisplay (editable) with its Python dependencies into a virtual environment:
#   scripts/install-python.sh VENV SPEC      e.g. scripts/install-python.sh .venv '.[test]'
# With uv where pip can fetch it (a fresh environment in about 8 s here, against pip's 24 s; the same versions),
# else with pip. uv does not read pip's configuration, so the package sources pip would use (its config files
# and PIP_* variables: index-url, extra-index-url, find-links, constraint) are handed to it; if uv fails for any
# reason, pip installs instead. Both compile the dependencies' bytecode up front (uv in parallel, about 6 s more
# here): where PYTHONDONTWRITEBYTECODE is set, as on these machines, a module without its .pyc is compiled again in
# every process that imports it (NumPy, SciPy, matplotlib and numba: 5.0 s a process, 2.6 s compiled; the suite
# starts dozens of processes: 257 s of pytest from a fresh clone, 200 s compiled).
set -euo pipefail
venv=$1 spec=$2
python=$venv/bin/python
with_pip() {
  "$python" -m pip install -q --upgrade pip
  "$python" -m pip install -q -e "$spec"
}
uv_sources() {
  local key value item indexes=0
  while IFS='=' read -r key value; do
    value=${value#\'} value=${value%\'}
    case ${key##*.} in
      index-url) echo --index-url; echo "$value"; indexes=$((indexes + 1)) ;;
      extra-index-url) for item in $value; do echo --extra-index-url; echo "$item"; indexes=$((indexes + 1)); done ;;
      find-links) for item in $value; do echo --find-links; echo "$item"; done ;;
      constraint) for item in $value; do echo --constraint; echo "$item"; done ;;
    esac
  done < <("$python" -m pip config list 2>/dev/null | sort -u)
  # pip takes the best version across all its indexes; uv's default stops at the first index that has a package
  [ "$indexes" -gt 0 ] && { echo --index-strategy; echo unsafe-best-match; }
  return 0
}
if "$python" -m pip install -q uv >/dev/null 2>&1 && [ -x "$venv/bin/uv" ]; then
  mapfile -t sources < <(uv_sources)
  if "$venv/bin/uv" pip install -q --compile-bytecode --python "$python" "${sources[@]}" -e "$spec"; then exit 0; fi
  echo "uv could not install; installing with pip" >&2
fi
with_pip
