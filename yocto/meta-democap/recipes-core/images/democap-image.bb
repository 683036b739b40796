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

# Service access: the public keys in ROOT_AUTHORIZED_KEYS (set it in local.conf or the kas
# file's local_conf_header) are installed for root. Without it nobody can log in: root has
# no password, and the image has no debug-tweaks.
ROOT_AUTHORIZED_KEYS ??= ""
ROOTFS_POSTPROCESS_COMMAND += "democap_root_authorized_keys"
democap_root_authorized_keys[doc] = "Installs ROOT_AUTHORIZED_KEYS as root's SSH keys"

democap_root_authorized_keys() {
    if [ -n "${ROOT_AUTHORIZED_KEYS}" ]; then
        install -d -m 0700 ${IMAGE_ROOTFS}${ROOT_HOME}/.ssh
        printf '%s\n' "${ROOT_AUTHORIZED_KEYS}" > ${IMAGE_ROOTFS}${ROOT_HOME}/.ssh/authorized_keys
        chmod 0600 ${IMAGE_ROOTFS}${ROOT_HOME}/.ssh/authorized_keys
    else
        bbwarn "ROOT_AUTHORIZED_KEYS is empty: the image has no way to log in for service"
    fi
}
