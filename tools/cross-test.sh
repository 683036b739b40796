#!/usr/bin/env bash
# Cross-builds the workspace for aarch64 (the box's CPU) and runs its tests under
# qemu-aarch64 user-mode emulation. Installs what it needs (Debian's gcc-aarch64-linux-gnu
# and qemu-user, rustup's aarch64 target). Tests that start the democap binary as a process,
# or time frame sets against short deadlines, are skipped here (listed below); they run
# natively in tools/test.sh.
set -euo pipefail
cd "$(dirname "$0")/.."

if ! command -v aarch64-linux-gnu-gcc >/dev/null || ! command -v qemu-aarch64 >/dev/null; then
    apt-get update -q >/dev/null
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q gcc-aarch64-linux-gnu qemu-user >/dev/null
fi
rustup target list --installed | grep -qx aarch64-unknown-linux-gnu \
    || rustup target add aarch64-unknown-linux-gnu
tools/setup.sh

export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc
# The v4l crate's bindgen reads the aarch64 kernel headers (linux-libc-dev-arm64-cross, with
# gcc-aarch64-linux-gnu), not the host's.
export BINDGEN_EXTRA_CLANG_ARGS_aarch64_unknown_linux_gnu="--sysroot=/usr/aarch64-linux-gnu"
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_RUNNER="qemu-aarch64 -L /usr/aarch64-linux-gnu"
# These spawn target/aarch64-.../democap as a child process: through binfmt_misc where it is
# registered, so on such machines they would run under emulation with timing they were not
# written for. They are skipped everywhere here (they run natively in tools/test.sh; the
# in-process tests cover the same code on aarch64, and tools/boot-test.sh runs the aarch64
# binary under systemd in an emulated arm64 machine).
skip=(--skip run_on_the_simulated_rig --skip a_bad_rig_file --skip calibrate_then_run
      --skip devices_with_none_present --skip a_config_file_with_an_unknown_key
      --skip under_systemd_it_says_ready
      --skip sighup_moves_the_stream --skip start_up_says_which_cameras
      --skip selftest_without_cameras --skip devices_names_what_it_cannot_read)
# The whole-loop allocation proof runs 10,000 frame sets with the model: minutes natively,
# hours under emulation. It runs natively in tools/test.sh; here the model crate's tract
# check (tract's aarch64 NEON kernels against onnxruntime's x86 outputs on the fixtures)
# and the in-process loop tests cover the aarch64 side.
skip+=(--skip ten_thousand_frame_sets_with_the_model)
# The camera-fault test times frame sets against a 30 ms deadline with the simulated cameras
# rendering on their threads; under emulation they render too slowly for any deadline that
# short, and the failing-model test runs the int8 model at the real 30 Hz. Both run natively
# in tools/test.sh.
skip+=(--skip a_stalled_and_a_late_camera --skip a_failing_model_call)
# The same for the unplug test (it counts frames of a 30 Hz rig against a 2 s absence) and
# the selftest (it judges each camera's frame rate).
skip+=(--skip a_camera_unplugged_mid_run --skip the_selftest_passes)
# The same for the health test: it judges a camera missing by a 100 ms set deadline.
skip+=(--skip without_its_calibration_file_the_box_streams_flagged)
echo "== [$SECONDS s] aarch64: build and test under qemu-aarch64"
cargo test --locked --no-fail-fast --workspace --target aarch64-unknown-linux-gnu -- "${skip[@]}"
echo "== [$SECONDS s] tools/cross-test.sh passed"
