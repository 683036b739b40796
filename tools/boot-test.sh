#!/usr/bin/env bash
# The emulated boot test (the field issue): an arm64 Debian root filesystem (debootstrap)
# with Debian's arm64 kernel boots under qemu-system-aarch64; systemd starts democap from the
# aarch64 build with the Yocto layer's own unit, udev rules and config (only the pose
# destination, the LED line and real-time scheduling differ, see below); the host receives
# pose frames over qemu's user network. In the guest, tools/boot-test/guest-checks.sh drives
# the gpiod trigger and LED paths against the kernel's GPIO character device and streams a
# vivid V4L2 device; its report comes back over the serial console.
#
#   tools/boot-test.sh            # about 15 min the first time (root filesystem), then ~2
#   tools/boot-test.sh --tools    # only step 1: the host's packages (apt-get)
#   tools/boot-test.sh --rootfs   # only steps 1 and 2: the packages and the root filesystem
#
# Needs root (debootstrap, binfmt_misc). Installs debootstrap, qemu-system-arm,
# qemu-user-static, qemu-user and the aarch64 cross gcc from Debian. The root filesystem is
# cached in target/boot-test/rootfs, or $DEMOCAP_BOOT_DIR/rootfs (remove it to rebuild).
# Exits 0 only if the host received solved pose frames from the guest and every guest check
# passed. .ci/run makes the root filesystem (--rootfs) beside tools/cross-test.sh, then runs
# the whole test (see docs/yocto.md for the time it takes).
set -euo pipefail
only=
case "${1:-}" in
    "") ;;
    --tools|--rootfs) only=$1 ;;
    *) echo "boot-test: unknown argument '$1' (expected --tools, --rootfs or nothing)" >&2; exit 64 ;;
esac
cd "$(dirname "$0")/.."
root=$(pwd)
work=${DEMOCAP_BOOT_DIR:-$root/target/boot-test}
mirror=${DEMOCAP_DEBIAN_MIRROR:-http://deb.debian.org/debian}
limit=${DEMOCAP_BOOT_LIMIT_SECS:-900}
want_solved=${DEMOCAP_BOOT_SOLVED:-20}
target=aarch64-unknown-linux-gnu
suite=bookworm
pkgs=systemd,systemd-sysv,udev,kmod,iproute2,linux-image-arm64,v4l-utils,gpiod
mkdir -p "$work"

say() { echo "boot-test: $*"; }

# 1. Tools.
# qemu-user is tools/cross-test.sh's runner: installed here too, so that when .ci/run makes
# the root filesystem beside the cross tests, no second apt-get runs during them.
if ! command -v debootstrap >/dev/null || ! command -v qemu-system-aarch64 >/dev/null \
    || [ ! -e /usr/libexec/qemu-binfmt/aarch64-binfmt-P ] || ! command -v qemu-aarch64 >/dev/null \
    || ! command -v aarch64-linux-gnu-gcc >/dev/null || ! command -v mkfs.ext4 >/dev/null; then
    apt-get update -q >/dev/null
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends \
        debootstrap qemu-system-arm qemu-user-static qemu-user gcc-aarch64-linux-gnu \
        libc6-dev-arm64-cross e2fsprogs >/dev/null
fi
rustup target list --installed | grep -qx $target || rustup target add $target
# The arm64 packages' scripts run under qemu-user through binfmt_misc.
[ -e /proc/sys/fs/binfmt_misc/register ] || mount -t binfmt_misc binfmt_misc /proc/sys/fs/binfmt_misc
[ -e /proc/sys/fs/binfmt_misc/qemu-aarch64 ] \
    || cat /usr/lib/binfmt.d/qemu-aarch64.conf > /proc/sys/fs/binfmt_misc/register

[ "$only" = --tools ] && exit 0

# 2. The root filesystem (cached).
# debootstrap mounts /proc and /sys inside the tree it builds; a run killed half-way (a
# session's end, CI's trap) leaves them mounted, and then no rm can remove that tree. So it
# builds into rootfs.partial, which is unmounted before it is removed, and is renamed only
# once complete.
rootfs=$work/rootfs
unmount_under() {
    awk -v d="$1" '$2 == d || index($2, d "/") == 1 { print $2 }' /proc/mounts | sort -r \
        | while read -r m; do umount -l "$m" || say "could not unmount $m"; done
}
remove_tree() {
    unmount_under "$1"
    rm -rf --one-file-system "$1"
}
if [ "$(cat "$work/rootfs.done" 2>/dev/null)" != "$suite $pkgs" ]; then
    say "debootstrap $suite arm64 into $rootfs (once; about 10 min)"
    partial=$rootfs.partial
    rm -f "$work/rootfs.done"
    remove_tree "$rootfs"
    remove_tree "$partial"
    trap 'unmount_under "$partial"' EXIT
    debootstrap --arch=arm64 --variant=minbase --include=$pkgs $suite "$partial" "$mirror" \
        > "$work/debootstrap.log" 2>&1 || { tail -20 "$work/debootstrap.log"; exit 1; }
    # The recipe's users and groups (GROUPADD_PARAM / USERADD_PARAM in democap_0.1.0.bb).
    chroot "$partial" groupadd -r gpio
    chroot "$partial" useradd -r -U -G video,plugdev,gpio -d /var/lib/democap \
        -s /usr/sbin/nologin democap
    unmount_under "$partial"
    trap - EXIT
    mv "$partial" "$rootfs"
    echo "$suite $pkgs" > "$work/rootfs.done"
fi
[ "$only" = --rootfs ] && { say "root filesystem ready in $rootfs"; exit 0; }

# 3. The aarch64 build: the binary and the board crate's GPIO chip tests.
say "cross-building democap for $target"
# The binary and the board crate's kernel tests (GPIO chip, V4L2 node, USB gadget; run in
# the guest against its kernel's drivers), taken from tools/cross-test.sh's build (the
# settings both source): after the cross tests nothing is rebuilt.
. tools/aarch64-build.sh
built=$(cargo test "${aarch64_test_build[@]}" -q --no-run --message-format=json \
    2>/dev/null | python3 -c 'import json,sys
for l in sys.stdin:
    m=json.loads(l)
    t=m.get("target", {})
    if m.get("reason")!="compiler-artifact" or not m.get("executable"): continue
    if t.get("name")=="democap" and t.get("kind")==["bin"] and not m["profile"]["test"]:
        print("bin", m["executable"])
    elif "democap-board" in m["package_id"] and t.get("kind")==["test"] \
            and t.get("name") in ("gpio_trigger", "v4l2_node", "usb_gadget"):
        print("test", m["executable"])') \
    || { say "FAILED: the aarch64 build (cargo test ${aarch64_test_build[*]} --no-run)"; exit 1; }
democap_bin=$(awk '$1 == "bin" { print $2 }' <<<"$built")
kernel_tests=$(awk '$1 == "test" { print $2 }' <<<"$built")
[ -n "$democap_bin" ] || { say "FAILED: the aarch64 democap binary was not built"; exit 1; }
[ "$(wc -w <<<"$kernel_tests")" = 3 ] || { say "FAILED: the kernel test binaries were not built"; exit 1; }

# 4. What the Yocto recipe installs, into the guest; the guest's changes to the config.
y=yocto/meta-democap/recipes-democap/democap/files
install -D -m 0755 "$democap_bin" "$rootfs/usr/bin/democap"
aarch64-linux-gnu-strip "$rootfs/usr/bin/democap"
for f in democap-int8 democap-fp32 democap-int8.view0 democap-int8.view1 \
         democap-fp32.view0 democap-fp32.view1; do
    install -D -m 0644 "model/$f.onnx" "$rootfs/usr/share/democap/$f.onnx"
done
install -D -m 0644 $y/democap.service "$rootfs/etc/systemd/system/democap.service"
install -D -m 0644 $y/99-democap.rules "$rootfs/etc/udev/rules.d/99-democap.rules"
port=$(python3 -c 'import socket; s=socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
# Pose frames to the host (qemu's user network: 10.0.2.2 is the host's 127.0.0.1); the
# status LED on the emulated PL061 GPIO chip's line 2; no SCHED_FIFO (under emulation a
# real-time thread that cannot keep up would starve the guest's own services); a 2 s frame
# set deadline and status interval (the simulated cameras render their images on the
# emulated CPU: far slower than a D415 delivers them).
sed -e "s|^udp = .*|udp = \"10.0.2.2:$port\"|" \
    -e 's|^status_led = .*|status_led = "9030000.pl061:2"|' \
    -e 's|^realtime = true|realtime = false|' \
    -e 's|^status_interval_secs = .*|status_interval_secs = 2.0|' \
    -e 's|^\[rig\]$|[rig]\nset_deadline_ms = 2000.0|' \
    $y/democap.toml > "$work/democap.toml"
install -D -m 0644 "$work/democap.toml" "$rootfs/etc/democap/democap.toml"
# Emulation runs ~20x slower than the board: longer start and watchdog limits.
install -D -m 0644 /dev/stdin "$rootfs/etc/systemd/system/democap.service.d/emulation.conf" <<'UNIT'
[Service]
TimeoutStartSec=600s
WatchdogSec=120s
UNIT
install -D -m 0755 tools/boot-test/guest-checks.sh "$rootfs/usr/local/bin/democap-boot-checks"
rm -rf "$rootfs/opt/democap-tests"
for t in $kernel_tests; do
    install -D -m 0755 "$t" "$rootfs/opt/democap-tests/$(basename "$t")"
done
install -D -m 0644 /dev/stdin "$rootfs/etc/systemd/system/democap-boot-checks.service" <<'UNIT'
[Unit]
Description=democap boot test checks
After=democap.service
Requires=democap.service
[Service]
Type=oneshot
ExecStartPre=/bin/sleep 20
ExecStart=/usr/local/bin/democap-boot-checks
StandardOutput=journal+console
[Install]
WantedBy=multi-user.target
UNIT
install -D -m 0644 /dev/stdin "$rootfs/etc/systemd/network/20-wired.network" <<'NET'
[Match]
Name=en*
[Network]
DHCP=yes
NET
echo democap-boot > "$rootfs/etc/hostname"
wants=$rootfs/etc/systemd/system/multi-user.target.wants
mkdir -p "$wants" "$rootfs/etc/systemd/system/network-online.target.wants"
ln -sf /etc/systemd/system/democap.service "$wants/democap.service"
ln -sf /etc/systemd/system/democap-boot-checks.service "$wants/democap-boot-checks.service"
ln -sf /lib/systemd/system/systemd-networkd.service "$wants/systemd-networkd.service"
ln -sf /lib/systemd/system/systemd-networkd-wait-online.service \
    "$rootfs/etc/systemd/system/network-online.target.wants/systemd-networkd-wait-online.service"
# For service: root logs in on the console without a password in this test image only.
chroot "$rootfs" passwd -d root >/dev/null

# 5. The disk image and the boot.
kernel=$(ls "$rootfs"/boot/vmlinuz-* | sort | tail -1)
initrd=$(ls "$rootfs"/boot/initrd.img-* | grep -v '\.new$' | sort | tail -1)
rm -f "$work/disk.img"
truncate -s 2G "$work/disk.img"
mkfs.ext4 -q -F -L root -d "$rootfs" "$work/disk.img"
console=$work/console.log
rm -f "$console"
since=$(python3 -c 'import time; print(time.time())')
say "booting (kernel $(basename "$kernel")); serial console in $console"
qemu-system-aarch64 -M virt -cpu cortex-a76 -smp 2 -m 2048 -display none -no-reboot \
    -kernel "$kernel" -initrd "$initrd" \
    -append "root=/dev/vda rw console=ttyAMA0 loglevel=4 systemd.journald.forward_to_console=1 panic=-1" \
    -drive file="$work/disk.img",if=none,format=raw,id=hd0 -device virtio-blk-pci,drive=hd0 \
    -netdev user,id=n0 -device virtio-net-pci,netdev=n0,romfile= \
    -serial file:"$console" -monitor none &
qemu=$!
trap 'kill $qemu 2>/dev/null || true' EXIT
python3 tools/boot-test/receive.py --port "$port" --since "$since" --solved "$want_solved" \
    --limit "$limit" --out "$work/received.json" > /dev/null &
receiver=$!
# Until the host has its solved frames and the guest's checks are done (they start 20 s
# after democap is up), the limit, or qemu's end.
while kill -0 $qemu 2>/dev/null; do
    if ! kill -0 $receiver 2>/dev/null && grep -aq "BOOTTEST done" "$console" 2>/dev/null; then
        break
    fi
    [ "$(python3 -c "import time; print(int(time.time() - $since))")" -ge "$limit" ] && break
    sleep 2
done
kill $receiver 2>/dev/null || true
wait $receiver 2>/dev/null || true
kill $qemu 2>/dev/null || true
wait $qemu 2>/dev/null || true

# 6. The report.
echo "== boot test report (console: $console)"
python3 - "$work/received.json" <<'PY'
import json, sys
s = json.load(open(sys.argv[1]))
print(f"host received {s['frames']} pose frames, {s['solved']} solved with 53 markers and 19 joints; "
      f"first frame {s['first_frame_secs']} s after boot, first solved {s['first_solved_secs']} s; "
      f"{s['cameras']} cameras in each; flags seen {s['flags_seen']}")
PY
grep -a "BOOTTEST" "$console" | grep -v 'say ' | sed 's/^.*BOOTTEST /guest: /' || true
grep -a "democap\[" "$console" | sed 's/^.*democap\[[0-9]*\]: /guest democap: /' | head -20 || true
ok=1
python3 -c "import json,sys; s=json.load(open('$work/received.json')); sys.exit(0 if s['solved'] >= $want_solved else 1)" \
    || { say "FAILED: fewer than $want_solved solved frames reached the host"; ok=0; }
grep -aq "BOOTTEST done" "$console" || { say "FAILED: the guest checks did not finish"; ok=0; }
if grep -a "BOOTTEST" "$console" | grep -q "FAILED"; then say "FAILED: a guest check failed"; ok=0; fi
[ $ok = 1 ] && say "passed"
[ $ok = 1 ]
