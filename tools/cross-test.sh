#!/usr/bin/env bash
# Cross-builds the workspace for aarch64 (the box's CPU) and runs its tests under
# qemu-aarch64 user-mode emulation. Installs what it needs (Debian's gcc-aarch64-linux-gnu
# and qemu-user, rustup's aarch64 target). Tests that start the democap binary as a process,
# or time frame sets against short deadlines, are skipped here (listed below); they run
# natively in tools/test.sh.
#
#   tools/cross-test.sh           # every other test: about 45 min on a slow 2-core machine
#   tools/cross-test.sh --quick   # what CI runs: also leaves out five image-level
#                                 # simulations (below) and counts 30 frame sets, not 1,000,
#                                 # in the core's allocation proof; about 15 min
#   tools/cross-test.sh --build-only  # builds the aarch64 tests and runs none: what .ci/run
#                                 # does with the rest of the hour where the aarch64 build
#                                 # is not cached yet (cargo keeps each crate it finishes)
set -euo pipefail
quick=0
build_only=0
case "${1:-}" in
    "") ;;
    --quick) quick=1 ;;
    --build-only) build_only=1 ;;
    *) echo "cross-test: unknown argument '$1' (expected --quick, --build-only or nothing)" >&2
       exit 64 ;;
esac
cd "$(dirname "$0")/.."

if ! command -v aarch64-linux-gnu-gcc >/dev/null || ! command -v qemu-aarch64 >/dev/null; then
    apt-get update -q >/dev/null
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q gcc-aarch64-linux-gnu qemu-user >/dev/null
fi
rustup target list --installed | grep -qx aarch64-unknown-linux-gnu \
    || rustup target add aarch64-unknown-linux-gnu
tools/setup.sh

. tools/aarch64-build.sh
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_RUNNER="qemu-aarch64 -L /usr/aarch64-linux-gnu"
# These spawn target/aarch64-.../democap (the last, democap-eval) as a child process,
# through binfmt_misc where it is registered: on such machines they would run under
# emulation with timing they were not written for, or not start at all (binfmt's qemu
# without `-L` finds no /lib/ld-linux-aarch64.so.1). They are skipped everywhere here (they
# run natively in tools/test.sh; the in-process tests cover the same code on aarch64, and
# tools/boot-test.sh runs the aarch64 binary under systemd in an emulated arm64 machine).
skip=(--skip run_on_the_simulated_rig --skip a_bad_rig_file --skip calibrate_then_run
      --skip devices_with_none_present --skip a_config_file_with_an_unknown_key
      --skip under_systemd_it_says_ready
      --skip sighup_moves_the_stream --skip start_up_says_which_cameras
      --skip selftest_without_cameras --skip devices_names_what_it_cannot_read
      --skip a_90_hz_rig_has_the_refinement
      --skip a_report_whose_reader_stopped)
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
# The same for the health test: it judges a camera missing by a 300 ms set deadline.
skip+=(--skip without_its_calibration_file_the_box_streams_flagged)
# The refinement's loop test needs ten solved frame sets of the fp32 model within the UDP
# receiver's 5 s silence: under emulation one model call takes about 12 s (CI's log of
# session 42: 4 of 90 sets solved, none received in time). It runs natively in
# tools/test.sh; the core's refine unit tests run here. The same for its confidence test
# (session 49), which needs ten solved sets too, and its lost-camera test (session 50),
# which needs solved sets during a 3 s unplug.
skip+=(--skip solved_frames_carry_markers_measured_by_two_cameras
      --skip each_marker_and_joint_is_sent_with_its_chance_of_being_within_50_mm
      --skip a_camera_unplugged_for_a_while_is_refined_as_lost)
# The lockstep test (session 54) solves twice 40 sets with the fp32 model and compares
# what its receiver got, which stops after 5 s of silence: far past that under emulation.
# It runs natively in tools/test.sh.
skip+=(--skip a_lockstep_run_solves_every_set_in_order)
# Its accuracy test solves 166 sets with the fp32 model (about 12 s a call under
# emulation); natively in tools/test.sh.
skip+=(--skip through_the_whole_loop_the_refinement_brings)
if [ $quick = 1 ]; then
    # The clip playback test (session 54) renders 180 simulated frame sets; natively in
    # tools/test.sh.
    skip+=(--skip a_clip_is_played_as_the_dataset_places_it)
    # Each renders hundreds of simulated frame sets, 1-6 min apiece under emulation (CI's
    # logs: 231 s, about 150 s, 113 s, 42 s, and 341 s for the control endpoint's 400
    # sets), and each runs natively in tools/test.sh. What they check on aarch64 is covered
    # here by the golden vectors (the core's results byte for byte), the renderer's
    # bit-identity test and the other simulated-rig and endpoint tests, which stay in.
    skip+=(--skip every_frame_finds_its_pulse --skip noise_on_statistics_stay_within_bounds
           --skip point_level_matches_image_level --skip single_camera_error_at_1_5m
           --skip status_recording_errors_and_discovery)
    # The subject calibration's loop tests run the fp32 model in the loop (about 10 s a
    # call under emulation: 251 s for the two in session 47) and run natively in
    # tools/test.sh; the core's calibration tests and the file format's run here.
    skip+=(--skip the_box_learns_the_subject --skip a_subject_file_given_at_start)
    # The core's allocation proof: 1,000 frame sets took 1,129 s under emulation; 30 after
    # the warm-up show an allocation on the aarch64 build as well.
    export DEMOCAP_ZERO_ALLOC_SETS=30
fi
if [ $build_only = 1 ]; then
    echo "== [$SECONDS s] aarch64: build the tests (--build-only)"
    cargo test "${aarch64_test_build[@]}" --no-run
    echo "== [$SECONDS s] tools/cross-test.sh --build-only: built"
    exit 0
fi
echo "== [$SECONDS s] aarch64: build and test under qemu-aarch64$([ $quick = 1 ] && echo ' (--quick)')"
cargo test "${aarch64_test_build[@]}" --no-fail-fast -- "${skip[@]}"
echo "== [$SECONDS s] tools/cross-test.sh passed"
