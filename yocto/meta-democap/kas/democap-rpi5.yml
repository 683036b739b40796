# kas build of the democap image for a Raspberry Pi 5:
#     kas build yocto/meta-democap/kas/democap-rpi5.yml
#
# From Yocto 6.0 (wrynose) on, poky is no longer one repository: bitbake, openembedded-core
# and meta-yocto (the poky distro) are separate, and each is released with a `yocto-6.0.N`
# tag. Those three are pinned to the 6.0.3 release tags. meta-openembedded and
# meta-raspberrypi have no release tags; they follow their wrynose branches.
#
# To pin every repository to a commit (tags can be moved upstream), run once on a machine
# that reaches the git servers, after a good build:
#     kas lock yocto/meta-democap/kas/democap-rpi5.yml
# and commit the democap-rpi5.lock.yml it writes next to this file; kas reads it on every
# later build. No lock file is committed yet: no build of this layer has run (the machines
# this layer was written on reach no git server). tools/check-kas.py validates this file
# against kas's own schema (run by tools/lint-yocto.sh).
header:
  version: 14

machine: raspberrypi5
distro: poky
target: democap-image

repos:
  meta-democap:
    path: yocto/meta-democap
  bitbake:
    url: https://git.openembedded.org/bitbake
    tag: yocto-6.0.3
    layers:
      .: disabled
  openembedded-core:
    url: https://git.openembedded.org/openembedded-core
    tag: yocto-6.0.3
    layers:
      meta:
  meta-yocto:
    url: https://git.yoctoproject.org/meta-yocto
    tag: yocto-6.0.3
    layers:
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
