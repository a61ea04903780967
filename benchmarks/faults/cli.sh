#!/usr/bin/env bash
# Each fault of issue 17 tried from the CLI: the command, its exit code, its last stderr line.
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
N="$ROOT/.venv/bin/ncl-nav"
WORK="$(mktemp -d)"; cd "$WORK"
try() { local label="$1"; shift; "$@" > out.txt 2> err.txt; rc=$?; echo "| $label | \`$*\` | $rc | $(grep -v 'pybullet build' err.txt | tail -1 | cut -c1-200) |"; }
rm -rf ds; $N dataset generate --domains office --samples 12 --resolution 64x48 --seed 0 --workers 1 --samples-per-shard 4 --out ds > /dev/null 2>&1
python3 -c "p='ds/shard-00001.npz'; b=open(p,'rb').read(); open(p,'wb').write(b[:len(b)//2])"
try "truncated shard: info" $N dataset info ds
try "truncated shard: verify" $N dataset verify ds
try "truncated shard: generate resumes" $N dataset generate --domains office --samples 12 --resolution 64x48 --seed 0 --workers 1 --samples-per-shard 4 --out ds
try "after the rebuild: verify" $N dataset verify ds
try "fss eval --lr nan" $N fss eval --methods ncl --shots 1 --seeds 1 --lr nan --out fss
try "benchmark safety --workers 0" $N benchmark safety --perceptions oracle --shields mask --episodes 2 --workers 0 --out bs
try "env render --steps -1" $N env render --steps -1 --out r.png
