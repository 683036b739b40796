#!/usr/bin/env bash
# Checks the crate map's arrows (ARCHITECTURE.md): the core depends only on its allowlist,
# and nothing below the app depends on the app. Exits non-zero naming the offending crate.
set -euo pipefail
cd "$(dirname "$0")/.."

# The core's whole normal dependency tree: no_std crates only (and their proc macros).
allowed_core="democap-core glam heapless libm serde serde_core serde_derive postcard cobs \
hash32 stable_deref_trait byteorder thiserror thiserror-impl proc-macro2 quote syn unicode-ident"
status=0
for crate in $(cargo tree -p democap-core -e normal --prefix none --offline 2>/dev/null \
    | sed 's/ v[0-9].*//' | sort -u); do
    if ! grep -qw -- "$crate" <<<"$allowed_core"; then
        echo "check-deps: democap-core depends on '$crate', which is not on its allowlist" >&2
        status=1
    fi
done

# No adapter, model or tool crate may depend on the binary.
for pkg in democap-board democap-sim democap-tools democap-calib democap-model; do
    if cargo tree -p "$pkg" -e normal --prefix none --offline 2>/dev/null \
        | grep -q '^democap v'; then
        echo "check-deps: $pkg depends on the app crate 'democap'" >&2
        status=1
    fi
done

# The simulator and the board adapters sit side by side: neither uses the other.
if cargo tree -p democap-sim -e normal --prefix none --offline | grep -q '^democap-board v'; then
    echo "check-deps: democap-sim depends on democap-board" >&2
    status=1
fi
if cargo tree -p democap-board -e normal --prefix none --offline | grep -q '^democap-sim v'; then
    echo "check-deps: democap-board depends on democap-sim" >&2
    status=1
fi
# Calibration runs on the box: it uses the core only, never the simulator.
if cargo tree -p democap-calib -e normal --prefix none --offline | grep -q '^democap-sim v'; then
    echo "check-deps: democap-calib depends on democap-sim" >&2
    status=1
fi
# The model crate loads and runs the network: the core and tract, no adapter, no simulator.
for dep in democap-board democap-sim democap-calib; do
    if cargo tree -p democap-model -e normal --prefix none --offline | grep -q "^$dep v"; then
        echo "check-deps: democap-model depends on $dep" >&2
        status=1
    fi
done
[ "$status" -eq 0 ] && echo "check-deps: crate map arrows hold"
exit "$status"
