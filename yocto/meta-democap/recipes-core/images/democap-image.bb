SUMMARY = "The democap box: a minimal image that boots into the capture service"
DESCRIPTION = "core-image-minimal with democap, systemd, networking and an SSH server for \
               service access (log in with the key in ROOT_AUTHORIZED_KEYS)."
BUGTRACKER = "https://example.invalid/democap/issues"
SECTION = "images"
LICENSE = "MIT"

inherit core-image

# systemd as init is set in the kas file's local.conf (INIT_MANAGER), a distro setting.
IMAGE_FEATURES += "ssh-server-dropbear"
IMAGE_INSTALL += "democap kernel-modules"
