#!/usr/bin/env bash
# The lean install: the wheel from `maturin build` in a fresh venv, without torch, used
# from outside the repository (README example, mako eval, mako simulate), first without
# and then with the `plot` extra. Run by `make test` (target test-wheel).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
py=${PY:-$root/.venv/bin/python}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
cd "$root"
"$py" -m maturin build --release -q -o "$tmp/dist" 2>&1 | grep -v "^📦\|^🍹\|^🔗\|^🐍\|^📡" || true
wheel=$(ls "$tmp"/dist/mako_rs-*.whl)
python3 -m venv "$tmp/venv"
"$tmp/venv/bin/pip" install -q "$wheel"
cd "$tmp"
if "$tmp/venv/bin/python" -c "import torch" 2>/dev/null; then echo "torch is installed with the wheel" >&2; exit 1; fi
if "$tmp/venv/bin/python" -c "import matplotlib" 2>/dev/null; then echo "matplotlib without the plot extra" >&2; exit 1; fi
# The README's Python example, as written.
sed -n '/^## Using it from Python/,/^## /p' "$root/README.md" | sed -n '/^```python$/,/^```$/p' | sed '1d;$d' > readme_example.py
"$tmp/venv/bin/python" readme_example.py > /dev/null
quick=(grn --episodes 1 --settings 3,3 --steps 30 --no-progress)
"$tmp/venv/bin/mako" eval "${quick[@]}" --out r1 2> err1.txt > /dev/null
grep -q "matplotlib is not installed" err1.txt && test -f r1/report.md && ! ls r1/*.png 2>/dev/null
if "$tmp/venv/bin/mako" simulate grn --out sim.png 2> err2.txt; then exit 1; fi
grep -q "pip install 'mako-rs\[plot\]'" err2.txt && ! grep -q Traceback err2.txt
if "$tmp/venv/bin/mako" train grn 2> err3.txt; then exit 1; fi
grep -q "pip install ./training" err3.txt
"$tmp/venv/bin/pip" install -q "$wheel[plot]"
"$tmp/venv/bin/mako" simulate grn --out sim.png > /dev/null && test -s sim.png
"$tmp/venv/bin/mako" eval "${quick[@]}" --out r2 > /dev/null && ls r2/*.png > /dev/null
echo "wheel: $(basename "$wheel") ($(du -h "$wheel" | cut -f1)) installs and runs without torch, with and without the plot extra"
