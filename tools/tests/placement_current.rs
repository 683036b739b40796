//! The committed marker placement is the fit of the real SFU take, and fits it well.
#![allow(clippy::unwrap_used, clippy::panic)] // test code: a panic is a failed test

use std::path::Path;

use democap_sim::placement::PLACEMENT;
use democap_tools::placement_fit::{fit_sfu, table_source};

#[test]
fn committed_placement_is_the_fit_of_the_sfu_take() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let fits = fit_sfu(&root.join("../shared/data")).unwrap();
    assert_eq!(fits.len(), 53);
    // The committed table (compiled into the simulator) is this fit, to the 6 decimals it is
    // written with (libm's sin/cos differ in the last bit between x86 and aarch64, so the
    // generated text itself can differ there).
    let stale = "board/sim/src/placement_table.rs is stale: run \
                 `cargo run -p democap-tools --bin democap-fit-placement`";
    for (f, committed) in fits.iter().zip(PLACEMENT.iter()) {
        let p = f.fit.placement;
        assert_eq!(
            p.parent, committed.parent,
            "{}: parent changed; {stale}",
            f.label
        );
        for k in 0..3 {
            let d = (p.offset_per_bone_length[k] - committed.offset_per_bone_length[k]).abs();
            let n = (p.normal_local[k] - committed.normal_local[k]).abs();
            assert!(d < 2e-5 && n < 2e-5, "{}: {stale}", f.label);
        }
    }
    assert!(table_source(&fits).contains("pub const PLACEMENT"));
    // Rigid markers fit to a few mm; the worst (the head, whose yaw the position-only frames
    // do not see) stays under 2 cm.
    let mut medians: Vec<f32> = fits.iter().map(|f| f.fit.median_residual_mm).collect();
    medians.sort_unstable_by(f32::total_cmp);
    assert!(medians[26] < 8.0, "median of medians {}", medians[26]);
    assert!(medians[52] < 20.0, "worst median {}", medians[52]);
    // The data decided the four substitutions onto the expected segments.
    for (label, sfu) in [
        ("LTHI", "LHIP"),
        ("RTHI", "RHIP"),
        ("LFRM", "LWRE"),
        ("RFRM", "RWRE"),
    ] {
        let f = fits.iter().find(|f| f.label == label).unwrap();
        assert_eq!(f.sfu_label, sfu);
    }
}

#[test]
fn missing_data_is_a_clear_error() {
    let e = fit_sfu(Path::new("/nonexistent")).unwrap_err();
    assert!(e.contains("0005_Jogging001.bvh.gz"), "{e}");
}
