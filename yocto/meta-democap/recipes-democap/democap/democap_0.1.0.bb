SUMMARY = "democap: four D415 depth cameras and 53 markers to live labelled motion capture"
DESCRIPTION = "The democap box firmware (DeMoCap, IJCV 2021): per-camera marker detection, \
               fusion, dual-view rendering and an int8 markers-to-pose network, streamed over UDP."
# The repository's public address is still a placeholder (Cargo.toml's `repository`).
HOMEPAGE = "https://example.invalid/democap"
BUGTRACKER = "https://example.invalid/democap/issues"
SECTION = "multimedia"
LICENSE = "MIT | Apache-2.0"
LIC_FILES_CHKSUM = "file://Cargo.toml;beginline=21;endline=21;md5=86b31c7756a1a7962f28b62856ed4f05"
CVE_PRODUCT = "democap"

# The v4l crate's bindgen needs libclang (oe-core's clang-native) and the target's kernel
# UAPI headers (see LIBCLANG_PATH below).
DEPENDS += "clang-native linux-libc-headers"

# The source is the tree this layer lives in (conf/layer.conf: DEMOCAP_SRC_DIR); a release
# build fetches a tag instead: DEMOCAP_SRC_URI = "git://HOST/democap.git;protocol=https;branch=main"
# with SRCREV set to the tag's commit.
DEMOCAP_SRC_URI ??= "file://${DEMOCAP_SRC_DIR};subdir=democap"
SRC_URI = "${DEMOCAP_SRC_URI} \
           file://democap.service \
           file://democap.toml \
           file://99-democap.rules \
           "
require democap-crates.inc

S = "${UNPACKDIR}/democap"

inherit cargo systemd useradd

# Only the box's binary, from the workspace.
CARGO_SRC_DIR = "firmware/app"
CARGO_BUILD_FLAGS += "--bin democap"

# The v4l crate's bindings are made by bindgen at build time: libclang from oe-core's
# clang-native, the kernel UAPI headers (videodev2.h) of the target sysroot. rusb builds its
# libusb from source (the vendored feature): no libusb package is needed.
export LIBCLANG_PATH = "${STAGING_LIBDIR_NATIVE}"
export BINDGEN_EXTRA_CLANG_ARGS = "--sysroot=${STAGING_DIR_TARGET}"

SYSTEMD_SERVICE:${PN} = "democap.service"
SYSTEMD_AUTO_ENABLE:${PN} = "enable"

USERADD_PACKAGES = "${PN}"
GROUPADD_PARAM:${PN} = "-r democap; -r plugdev; -r gpio"
USERADD_PARAM:${PN} = "-r -g democap -G video,plugdev,gpio -d ${localstatedir}/lib/democap -s /sbin/nologin democap"

do_install:append() {
    install -d ${D}${sysconfdir}/democap
    install -m 0644 ${UNPACKDIR}/democap.toml ${D}${sysconfdir}/democap/democap.toml
    install -d ${D}${systemd_system_unitdir}
    install -m 0644 ${UNPACKDIR}/democap.service ${D}${systemd_system_unitdir}/democap.service
    install -d ${D}${nonarch_base_libdir}/udev/rules.d
    install -m 0644 ${UNPACKDIR}/99-democap.rules ${D}${nonarch_base_libdir}/udev/rules.d/99-democap.rules
    install -d ${D}${datadir}/democap
    for f in democap-int8 democap-fp32 democap-int8.view0 democap-int8.view1 \
             democap-fp32.view0 democap-fp32.view1; do
        install -m 0644 ${S}/model/$f.onnx ${D}${datadir}/democap/$f.onnx
    done
    install -d ${D}${docdir}/democap
    install -m 0644 ${S}/README.md ${D}${docdir}/democap/README.md
}

CONFFILES:${PN} = "${sysconfdir}/democap/democap.toml"
FILES:${PN} += "${nonarch_base_libdir}/udev/rules.d/99-democap.rules"
RDEPENDS:${PN} += "udev"
