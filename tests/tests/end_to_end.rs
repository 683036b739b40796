//! The simulated rig through detection and fusion: the foundation's end-to-end checks.
#![allow(clippy::unwrap_used, clippy::panic)] // test code: a panic is a failed test

use std::sync::Arc;

use democap_sim::{NoiseConfig, ProceduralWalk};
use democap_tests::{percentile, pipeline, rig, score, step};

#[test]
fn noise_off_recovers_every_visible_marker_within_2mm() {
    let mut r = rig(NoiseConfig::off(), 5, Arc::new(ProceduralWalk::new(5)));
    let mut p = pipeline(&r);
    let mut observable_total = 0u32;
    let mut worst = 0.0f32;
    for frame in 0..60 {
        let stats = step(&mut r, &mut p);
        assert!(!stats.empty, "frame {frame}: empty cloud");
        let m = score(&r, &p, 2.0);
        assert_eq!(
            m.recovered, m.observable,
            "frame {frame}: {} of {} visible markers recovered within 2 mm",
            m.recovered, m.observable
        );
        assert_eq!(m.ghosts + m.duplicates, 0, "frame {frame}: extra points");
        observable_total += m.observable;
        for e in m.error_mm.iter().flatten() {
            worst = worst.max(*e);
        }
    }
    // The rig must actually see most of the suit, or the test proves little.
    assert!(observable_total as f32 / 60.0 > 40.0, "{observable_total}");
    println!(
        "noise off: worst error {worst:.3} mm, {:.1} markers visible per frame",
        observable_total as f32 / 60.0
    );
}

#[test]
fn noise_on_statistics_stay_within_bounds() {
    let mut r = rig(NoiseConfig::default(), 9, Arc::new(ProceduralWalk::new(9)));
    let mut p = pipeline(&r);
    let frames = 150;
    let gate_mm = 100.0;
    let (mut observable, mut recovered, mut outliers, mut duplicates, mut points) =
        (0u32, 0u32, 0u32, 0u32, 0u32);
    let mut reflections = 0u32;
    let mut errors = Vec::new();
    for _ in 0..frames {
        step(&mut r, &mut p);
        let m = score(&r, &p, gate_mm);
        observable += m.observable;
        recovered += m.recovered;
        outliers += m.ghosts;
        reflections += r.cameras.iter().map(|c| c.truth().ghosts).sum::<u32>();
        duplicates += m.duplicates;
        points += m.cloud_points;
        errors.extend(m.error_mm.iter().flatten());
    }
    let recall = recovered as f32 / observable as f32;
    let per_frame = |n: u32| n as f32 / frames as f32;
    let median = percentile(&mut errors, 50.0);
    let p90 = percentile(&mut errors, 90.0);
    println!(
        "noise on ({frames} frames, gate {gate_mm} mm): recall {recall:.3}; per frame \
         {:.1} observable markers, {:.1} cloud points, {:.1} duplicates, {:.1} outliers \
         (ghost reflections drawn: {:.2}); error median {median:.1} mm, p90 {p90:.1} mm",
        per_frame(observable),
        per_frame(points),
        per_frame(duplicates),
        per_frame(outliers),
        per_frame(reflections),
    );
    // Bounds with margin around the values measured in docs/simulator.md. Outliers are
    // points over the gate from every marker: ghost reflections plus observations from far
    // cameras, whose depth error grows with distance squared. A broken detector fails the
    // recall, a biased depth or pose the error band, a box filter letting the floor through
    // the outliers; fusion is pinned exactly by the noise-off test.
    assert!(recall > 0.8, "recall {recall}");
    assert!(
        per_frame(observable) > 35.0,
        "observable {}",
        per_frame(observable)
    );
    assert!(
        per_frame(duplicates) < 25.0,
        "duplicates {}",
        per_frame(duplicates)
    );
    assert!(
        per_frame(outliers) < 15.0,
        "outliers {}",
        per_frame(outliers)
    );
    assert!(median > 15.0 && median < 40.0, "median {median}");
    assert!(p90 < 90.0, "p90 {p90}");
}
