//! Calibration on the simulated rig with realistic noise: recovered poses against the truth,
//! the downstream effect, bump detection, and every refusal (docs/calibration.md).
#![allow(clippy::unwrap_used, clippy::panic)] // test code: a panic is a failed test

use democap_calib::CalibError;
use democap_calib::bump::BumpMonitor;
use democap_calib::file::CalibrationFile;
use democap_calib::math::rotation_angle_deg;
use democap_calib::objects::{DEFAULT_OBJECTS_TOML, Objects};
use democap_calib::solve::{Collector, solve};
use democap_core::body::MARKER_COUNT;
use democap_core::detect::Observations;
use democap_core::fuse::{FusionConfig, RawCloud, fuse_observations};
use democap_sim::body::{BodyPose, MarkerState, markers};
use democap_sim::points::PointSim;
use democap_sim::{MotionSource, ProceduralWalk, RigConfig};
use democap_tests::calib::{
    affine, camera_infos, floor_step, reexpress, sim_world_from_lframe, wave,
};
use glam::{DAffine3, DQuat};

fn calibrate(cfg: &RigConfig, seed: u64) -> (Vec<DAffine3>, democap_calib::solve::Solution, usize) {
    let objects = Objects::from_toml(DEFAULT_OBJECTS_TOML).unwrap();
    let mut sim = PointSim::new(cfg, seed).unwrap();
    let mut c = Collector::new(camera_infos(cfg), objects);
    let frames = wave(&mut sim, &mut c, seed, 3000);
    let floor = floor_step(&mut sim, &objects);
    let s = solve(&c, &floor).unwrap();
    // The calibration's world is the L-frame's; bring it into the simulator's world.
    let believed = s
        .cameras
        .iter()
        .map(|cam| sim_world_from_lframe() * cam.world_from_camera)
        .collect();
    (believed, s, frames)
}

/// Camera models (f32) of believed poses, with the rig's intrinsics.
fn models_of(cfg: &RigConfig, poses: &[DAffine3]) -> Vec<democap_core::frame::CameraModel> {
    poses
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let m = cfg.camera_model(i).unwrap();
            let r = p.matrix3.as_mat3();
            let a = glam::Affine3A::from_mat3_translation(r, p.translation.as_vec3());
            democap_core::frame::CameraModel::new(m.id(), *m.intrinsics(), a).unwrap()
        })
        .collect()
}

/// Oracle marker error (nearest raw point per observed true marker) over walking frames.
fn oracle_error_mm(cfg: &RigConfig, truth: &[DAffine3], believed: &[DAffine3]) -> f64 {
    let mut sim = PointSim::new(cfg, 5).unwrap();
    let walk = ProceduralWalk::new(5);
    let mut obs = Observations::new();
    let mut cloud = RawCloud::new();
    let (mut sum, mut n) = (0.0f64, 0usize);
    for f in 0..150u64 {
        let mut pose = BodyPose::default();
        walk.sample(f * 33_333_333, &mut pose);
        let mut m = [MarkerState::default(); MARKER_COUNT];
        markers(&pose, &mut m);
        obs.clear();
        let t = sim.observe(&pose, 0xff, &mut obs);
        let moved = reexpress(&mut obs, truth, believed);
        fuse_observations(moved.as_slice(), &FusionConfig::default(), &mut cloud);
        for (i, mk) in m.iter().enumerate() {
            if t.seen_by[i] == 0 {
                continue;
            }
            let d = cloud
                .points()
                .iter()
                .map(|p| p.position_world_mm.distance(mk.position_mm))
                .fold(f32::INFINITY, f32::min);
            sum += d as f64;
            n += 1;
        }
    }
    sum / n as f64
}

#[test]
fn recovers_the_rig_within_10mm_and_half_a_degree_and_flags_bumps() {
    let cfg = RigConfig::default_rig().unwrap();
    let truth: Vec<DAffine3> = (0..4)
        .map(|i| affine(&cfg.camera_model(i).unwrap()))
        .collect();
    let (believed, solution, frames) = calibrate(&cfg, 11);
    let mut worst_mm = 0.0f64;
    let mut worst_deg = 0.0f64;
    for (k, (t, b)) in truth.iter().zip(&believed).enumerate() {
        let dp = t.translation.distance(b.translation);
        let dq = DQuat::from_mat3(&t.matrix3) * DQuat::from_mat3(&b.matrix3).inverse();
        let deg = rotation_angle_deg(dq);
        println!(
            "camera {k}: position error {dp:.2} mm, rotation error {deg:.3} deg, reprojection \
             {:.3} px, grade {}, {} samples",
            solution.cameras[k].residual_px,
            solution.cameras[k].grade(),
            solution.cameras[k].samples
        );
        worst_mm = worst_mm.max(dp);
        worst_deg = worst_deg.max(deg);
    }
    println!(
        "wave: {frames} frames ({:.1} s), wand length RMS {:.2} mm; worst position {worst_mm:.2} mm, \
         worst rotation {worst_deg:.3} deg",
        frames as f64 / 30.0,
        solution.wand_length_rms_mm
    );
    assert!(worst_mm < 10.0, "position error {worst_mm} mm");
    assert!(worst_deg < 0.5, "rotation error {worst_deg} deg");

    // Downstream: the raw cloud's error with the estimated calibration vs the true one.
    let with_truth = oracle_error_mm(&cfg, &truth, &truth);
    let with_estimate = oracle_error_mm(&cfg, &truth, &believed);
    println!(
        "downstream (nearest raw point per observed marker): {with_truth:.2} mm with the true \
         calibration, {with_estimate:.2} mm with the estimated one"
    );
    assert!((with_estimate - with_truth).abs() < 2.0);

    // The file round-trips, and refuses other cameras.
    let file = CalibrationFile::from_solution(&solution, "2026-12-13T00:00:00Z");
    let text = file.to_toml().unwrap();
    let back = CalibrationFile::from_toml(&text).unwrap();
    assert_eq!(back.camera.len(), 4);
    assert!(back.check_serials(&[(0, "SIM-0"), (1, "SIM-1")]).is_ok());
    let e = back.check_serials(&[(1, "842412345678")]).unwrap_err();
    assert!(matches!(e, CalibError::WrongCameras(_)), "{e}");
    assert!(e.to_string().contains("SIM-1"));
    assert!(CalibrationFile::from_toml("format = 1\n[[camera]]\nid = 0\n").is_err());
    let bent = text.replacen("rotation = [[", "rotation = [[2.0, ", 1);
    assert!(
        CalibrationFile::from_toml(&bent).is_err(),
        "a non-rigid pose must be refused"
    );

    // Bumps: the box keeps the calibration; camera 1 moves 3 cm, camera 2 turns 2 degrees.
    for (camera, label) in [(1usize, "moved 30 mm"), (2, "turned 2 degrees")] {
        let mut moved = cfg.clone();
        if camera == 1 {
            moved.cameras[1].position_mm[0] += 30.0;
        } else {
            let c = &mut moved.cameras[2];
            let dir = glam::Vec3::from(c.look_at_mm) - glam::Vec3::from(c.position_mm);
            let turned = glam::Quat::from_rotation_y(2f32.to_radians()) * dir;
            c.look_at_mm = (glam::Vec3::from(c.position_mm) + turned).to_array();
        }
        let moved_truth: Vec<DAffine3> = (0..4)
            .map(|i| affine(&moved.camera_model(i).unwrap()))
            .collect();
        let mut monitor = BumpMonitor::new(models_of(&cfg, &believed));
        let mut sim = PointSim::new(&cfg, 21).unwrap();
        let mut sim_moved = PointSim::new(&moved, 21).unwrap();
        let walk = ProceduralWalk::new(21);
        let mut obs = Observations::new();
        let mut flagged_at = None;
        for f in 0..240u64 {
            let mut pose = BodyPose::default();
            walk.sample(f * 33_333_333, &mut pose);
            obs.clear();
            let box_view = if f < 120 {
                sim.observe(&pose, 0xff, &mut obs);
                reexpress(&mut obs, &truth, &believed)
            } else {
                sim_moved.observe(&pose, 0xff, &mut obs);
                reexpress(&mut obs, &moved_truth, &believed)
            };
            monitor.add(box_view.as_slice());
            let flagged: Vec<u8> = monitor
                .agreement()
                .iter()
                .filter(|a| a.moved)
                .map(|a| a.camera_id)
                .collect();
            if f < 120 {
                assert!(flagged.is_empty(), "frame {f}: false alarm on {flagged:?}");
            } else if flagged_at.is_none() && flagged.contains(&(camera as u8)) {
                flagged_at = Some(f - 120);
                let said = monitor.messages();
                assert!(
                    said.iter()
                        .any(|m| m.contains(&format!("camera {camera} moved: recalibrate"))),
                    "{said:?}"
                );
                assert_eq!(
                    flagged,
                    vec![camera as u8],
                    "only the moved camera is flagged"
                );
            }
        }
        let after = flagged_at.unwrap_or_else(|| panic!("camera {camera} {label}: never flagged"));
        println!(
            "camera {camera} {label}: flagged after {:.1} s",
            after as f64 / 30.0
        );
        assert!(after <= 90, "flagged only after {after} frames");
    }
}

#[test]
fn refuses_bad_waves_with_reasons() {
    let cfg = RigConfig::default_rig().unwrap();
    let objects = Objects::from_toml(DEFAULT_OBJECTS_TOML).unwrap();
    let mut sim = PointSim::new(&cfg, 3).unwrap();
    // Waving nothing.
    let mut c = Collector::new(camera_infos(&cfg), objects);
    let mut obs = Observations::new();
    for _ in 0..100 {
        obs.clear();
        sim.observe_markers(
            &democap_sim::props::nobody(),
            &democap_sim::props::no_markers(),
            0xff,
            &mut obs,
        );
        c.add_frame(&democap_tests::calib::per_camera(&sim, &obs));
    }
    let e = solve(&c, &[]).unwrap_err().to_string();
    assert!(e.contains("camera 0") && e.contains("at least 60"), "{e}");
    assert!(
        c.progress()[0]
            .advice
            .as_ref()
            .unwrap()
            .contains("wave in the")
    );
    // Waving only in front of camera 0: the others never pair up.
    let mut c = Collector::new(camera_infos(&cfg), objects);
    let mut only0 = PointSim::new(&cfg, 4).unwrap();
    let w = democap_sim::props::WandMotion::new(150.0, 350.0, 4);
    for f in 0..600 {
        obs.clear();
        only0.observe_markers(
            &democap_sim::props::nobody(),
            &w.markers(f as f32 / 30.0),
            0b0001,
            &mut obs,
        );
        c.add_frame(&democap_tests::calib::per_camera(&only0, &obs));
    }
    let e = solve(&c, &[]).unwrap_err().to_string();
    assert!(e.contains("camera 1"), "{e}");
    // Two wands in view: frames refused and counted.
    let mut c = Collector::new(camera_infos(&cfg), objects);
    let mut m = democap_sim::props::no_markers();
    for (k, (start, dir)) in [
        (
            glam::Vec3::new(-500.0, 900.0, 100.0),
            glam::Vec3::new(0.6, 0.8, 0.0),
        ),
        (
            glam::Vec3::new(250.0, 1300.0, -200.0),
            glam::Vec3::new(0.0, 0.6, 0.8),
        ),
    ]
    .iter()
    .enumerate()
    {
        for (j, d) in [0.0f32, 150.0, 500.0].iter().enumerate() {
            m[3 * k + j].position_mm = *start + *dir * *d;
        }
    }
    for _ in 0..30 {
        obs.clear();
        sim.observe_markers(&democap_sim::props::nobody(), &m, 0xff, &mut obs);
        c.add_frame(&democap_tests::calib::per_camera(&sim, &obs));
    }
    assert!(
        c.several_wands >= 25,
        "{} of 30 frames refused",
        c.several_wands
    );
    assert!(
        c.samples.len() <= 5,
        "{} two-wand frames kept",
        c.samples.len()
    );
    // No L-frame on the floor.
    let mut c = Collector::new(camera_infos(&cfg), objects);
    wave(&mut sim, &mut c, 8, 3000);
    let e = solve(&c, &[]).unwrap_err().to_string();
    assert!(e.contains("no L-frame"), "{e}");
}
