//! The committed golden vectors are exactly what the code produces now.
#![allow(clippy::unwrap_used, clippy::panic)] // test code: a panic is a failed test

use std::path::Path;

use democap_tools::golden::build;
use democap_tools::npy;

#[test]
fn committed_golden_vectors_are_current() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/golden");
    let files = build().unwrap();
    assert!(files.len() > 10);
    for f in &files {
        let path = dir.join(&f.name);
        let committed = std::fs::read(&path).unwrap_or_else(|e| {
            panic!(
                "{}: {e}; regenerate with `cargo run -p democap-tools --bin democap-golden`",
                path.display()
            )
        });
        assert!(
            committed == f.bytes,
            "{} differs from what the code produces now; if the change is intended, regenerate \
             with `cargo run -p democap-tools --bin democap-golden` and update the training code",
            f.name
        );
        if f.name.ends_with(".npy") {
            let (_, data) = npy::decode_f32(&committed).unwrap();
            assert!(
                data.iter().all(|v| v.is_finite()),
                "{} has non-finite values",
                f.name
            );
        }
    }
}
