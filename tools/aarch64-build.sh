# Sourced by tools/cross-test.sh and tools/boot-test.sh: how the workspace is cross-built
# for aarch64. The boot test takes its binary and kernel tests from the cross tests' build,
# so both must build with these same settings and arguments: other packages or features
# (a `-p` build) recompile v4l, the board crate and their dependents.
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc
# The v4l crate's bindgen reads the aarch64 kernel headers (linux-libc-dev-arm64-cross, with
# gcc-aarch64-linux-gnu), not the host's.
export BINDGEN_EXTRA_CLANG_ARGS_aarch64_unknown_linux_gnu="--sysroot=/usr/aarch64-linux-gnu"
# shellcheck disable=SC2034 # used by the scripts that source this file
aarch64_test_build=(--locked --workspace --target aarch64-unknown-linux-gnu)
