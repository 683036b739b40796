# kas build of the democap image for a Raspberry Pi 5: `kas build yocto/meta-democap/kas/democap-rpi5.yml`
# The three upstream layers follow their wrynose branches. They are not pinned to commits
# yet: no build of this layer has run (these machines cannot reach the Yocto git servers).
# Add `commit:` lines with the revisions of the first good build.
header:
  version: 14

machine: raspberrypi5
distro: poky
target: democap-image

repos:
  meta-democap:
    path: yocto/meta-democap
  poky:
    url: https://git.yoctoproject.org/poky
    branch: wrynose
    layers:
      meta:
      meta-poky:
  meta-openembedded:
    url: https://git.openembedded.org/meta-openembedded
    branch: wrynose
    layers:
      meta-oe:
  meta-raspberrypi:
    url: https://git.yoctoproject.org/meta-raspberrypi
    branch: wrynose

local_conf_header:
  democap: |
    INIT_MANAGER = "systemd"
    LICENSE_FLAGS_ACCEPTED = "synaptics-killswitch"
    ENABLE_UART = "1"
