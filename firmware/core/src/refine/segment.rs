//! Rigid segments: the similarity (rotation, scale, translation) that best maps a body
//! segment's template onto the markers measured on it (Horn's quaternion method,
//! [`crate::math::horn_rotation`], which the calibration's rigid registration uses too). A simulated or real marker sits on its bone at a fixed offset, so
//! three or more measured markers of one segment place its joints and its other markers.

use glam::{Quat, Vec3};

/// A joint fixed on a body segment: where it sits in the segment's template.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SegmentJoint {
    /// The segment (the joint id of the bone its markers are fixed on).
    pub segment: u8,
    pub joint: u8,
    pub template_mm: [f32; 3],
    /// How far the joint strays from that place over the training split, RMS, mm.
    pub spread_mm: f32,
}

/// `p -> rotation * (scale * p) + translation`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Similarity {
    pub rotation: Quat,
    pub scale: f32,
    pub translation: Vec3,
}

impl Similarity {
    pub fn apply(&self, p: Vec3) -> Vec3 {
        self.rotation * (p * self.scale) + self.translation
    }
}

/// The similarity minimizing `sum |fit(template[k]) - measured[k]|^2` over the pairs given
/// (`with_scale = false`: scale 1). `None` for fewer than three pairs or a degenerate
/// (collinear) template.
pub fn fit_similarity(
    pairs: impl Iterator<Item = (Vec3, Vec3)> + Clone,
    with_scale: bool,
) -> Option<Similarity> {
    let mut n = 0usize;
    let (mut ca, mut cb) = (Vec3::ZERO, Vec3::ZERO);
    for (a, b) in pairs.clone() {
        ca += a;
        cb += b;
        n += 1;
    }
    if n < 3 {
        return None;
    }
    ca /= n as f32;
    cb /= n as f32;
    let mut s = [[0.0f64; 3]; 3];
    let mut spread_a = 0.0f64;
    for (a, b) in pairs.clone() {
        let (a, b) = (a - ca, b - cb);
        let (a, b) = (a.to_array(), b.to_array());
        for i in 0..3 {
            spread_a += f64::from(a[i]) * f64::from(a[i]);
            for j in 0..3 {
                s[i][j] += f64::from(a[i]) * f64::from(b[j]);
            }
        }
    }
    if spread_a < 1e-6 {
        return None;
    }
    let [w, x, y, z] = crate::math::horn_rotation(s);
    let rotation = Quat::from_xyzw(x as f32, y as f32, z as f32, w as f32).normalize();
    if !rotation.is_finite() {
        return None;
    }
    let scale = if with_scale {
        let mut num = 0.0f64;
        for (a, b) in pairs {
            num += f64::from((b - cb).dot(rotation * (a - ca)));
        }
        (num / spread_a) as f32
    } else {
        1.0
    };
    if !(scale.is_finite() && scale > 0.0) {
        return None;
    }
    Some(Similarity {
        rotation,
        scale,
        translation: cb - rotation * (ca * scale),
    })
}

/// Most markers one segment has.
pub const MAX_MEMBERS: usize = 8;
/// Most candidate points one segment's match looks at.
pub const MAX_CANDIDATES: usize = 24;

/// The best rigid match of a segment's markers to measured points.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SegmentMatch {
    pub fit: Similarity,
    /// Per member: the candidate point it matched.
    pub points: [Option<u8>; MAX_MEMBERS],
    pub inliers: u8,
    /// Members not matched to a point that lie on one of the rays given.
    pub rays_hit: u8,
    /// Mean distance of the fitted members from their predicted places, mm.
    pub prior_mm: f32,
}

/// Matches a segment's `template` (its members' template places) to measured `points` by
/// shape: every triple of members whose three distances the distances of a triple of points
/// repeat (within `tolerance_mm` plus `tolerance_share` of the distance), each point within
/// `prior_gate_mm` of its member's `predicted` place, seeds a fit; each
/// other member joins at the nearest free point within `inlier_mm` of its fitted place. The
/// match with the most members wins, the one nearest the `predicted` places (mean, at most
/// `prior_gate_mm`) among equals; a fit scaling the template outside `scale_range` is none.
/// With `rays` (single-camera measurements), a member no point joined but within
/// `ray_gate_mm` of one of them counts too (`rays_hit`), and the most members matched or
/// on rays wins.
#[allow(clippy::too_many_arguments, clippy::needless_range_loop)] // index loops over parallel tables
pub fn match_segment(
    template: &[Vec3],
    predicted: &[Vec3],
    points: &[Vec3],
    tolerance_mm: f32,
    tolerance_share: f32,
    inlier_mm: f32,
    prior_gate_mm: f32,
    scale_range: (f32, f32),
    rays: &[Ray],
    ray_gate_mm: f32,
) -> Option<SegmentMatch> {
    let m = template.len().min(predicted.len()).min(MAX_MEMBERS);
    let n = points.len().min(MAX_CANDIDATES);
    if m < 3 || n < 3 {
        return None;
    }
    // The distances once; a seed's point lies within the prior gate of its member's place.
    let mut point_mm = [[0.0f32; MAX_CANDIDATES]; MAX_CANDIDATES];
    for p in 0..n {
        for q in 0..n {
            point_mm[p][q] = points[p].distance(points[q]);
        }
    }
    let mut template_mm = [[0.0f32; MAX_MEMBERS]; MAX_MEMBERS];
    let mut near = [[false; MAX_CANDIDATES]; MAX_MEMBERS];
    for a in 0..m {
        for b in 0..m {
            template_mm[a][b] = template[a].distance(template[b]);
        }
        for p in 0..n {
            near[a][p] = points[p].distance(predicted[a]) < prior_gate_mm;
        }
    }
    let compatible = |a: usize, b: usize, p: usize, q: usize| {
        let d = template_mm[a][b];
        p != q && near[b][q] && (point_mm[p][q] - d).abs() < tolerance_mm + tolerance_share * d
    };
    let mut best: Option<SegmentMatch> = None;
    for a in 0..m {
        for b in (a + 1)..m {
            for c in (b + 1)..m {
                for p in 0..n {
                    if !near[a][p] {
                        continue;
                    }
                    for q in 0..n {
                        if !compatible(a, b, p, q) {
                            continue;
                        }
                        for r in 0..n {
                            if !(compatible(a, c, p, r) && compatible(b, c, q, r)) {
                                continue;
                            }
                            let seed = [(a, p), (b, q), (c, r)];
                            let Some(fit) = fit_similarity(
                                seed.iter().map(|&(i, k)| (template[i], points[k])),
                                true,
                            ) else {
                                continue;
                            };
                            if fit.scale < scale_range.0 || fit.scale > scale_range.1 {
                                continue;
                            }
                            let mut taken = [false; MAX_CANDIDATES];
                            let mut matched = [None; MAX_MEMBERS];
                            for &(i, k) in &seed {
                                taken[k] = true;
                                matched[i] = Some(k as u8);
                            }
                            let mut inliers = 3u8;
                            let mut prior = 0.0;
                            for i in 0..m {
                                let at = fit.apply(template[i]);
                                prior += at.distance(predicted[i]);
                                if matched[i].is_some() {
                                    continue;
                                }
                                let mut nearest = (inlier_mm, None);
                                for (k, pt) in points.iter().enumerate().take(n) {
                                    let d = pt.distance(at);
                                    if !taken[k] && d < nearest.0 {
                                        nearest = (d, Some(k));
                                    }
                                }
                                if let (_, Some(k)) = nearest {
                                    taken[k] = true;
                                    matched[i] = Some(k as u8);
                                    inliers += 1;
                                }
                            }
                            let prior_mm = prior / m as f32;
                            if prior_mm > prior_gate_mm {
                                continue;
                            }
                            let mut rays_hit = 0u8;
                            for i in 0..m {
                                if matched[i].is_some() {
                                    continue;
                                }
                                let at = fit.apply(template[i]);
                                if rays
                                    .iter()
                                    .any(|r| r.off_ray_mm(at).is_some_and(|d| d < ray_gate_mm))
                                {
                                    rays_hit += 1;
                                }
                            }
                            let better = match &best {
                                None => true,
                                Some(b) => {
                                    let (now, then) = (inliers + rays_hit, b.inliers + b.rays_hit);
                                    now > then || (now == then && prior_mm < b.prior_mm)
                                }
                            };
                            if better {
                                best = Some(SegmentMatch {
                                    fit,
                                    points: matched,
                                    inliers,
                                    rays_hit,
                                    prior_mm,
                                });
                            }
                        }
                    }
                }
            }
        }
    }
    best
}

/// A single-camera measurement: the marker lies on the ray from `origin` along the unit
/// `direction`, between `near_mm` and `far_mm` from the origin (its measured depth give or
/// take the depth error).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ray {
    pub origin: Vec3,
    pub direction: Vec3,
    pub near_mm: f32,
    pub far_mm: f32,
}

impl Ray {
    /// How far `p` is from the ray, mm; `None` where `p` is outside the measured depths.
    pub fn off_ray_mm(&self, p: Vec3) -> Option<f32> {
        let along = (p - self.origin).dot(self.direction);
        (along >= self.near_mm && along <= self.far_mm).then(|| self.off_line_mm(p))
    }

    /// How far `p` is from the ray's whole line, whatever the depth, mm.
    pub fn off_line_mm(&self, p: Vec3) -> f32 {
        let rel = p - self.origin;
        (rel - self.direction * rel.dot(self.direction)).length()
    }
}

/// Steps of the hinge search's turn, a full circle.
pub const HINGE_STEPS: usize = 120;

/// How [`hinge_fit`] searches.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TurnSearch {
    /// A member this near a ray is on it; one farther costs this, mm.
    pub gate_mm: f32,
    /// What a turn away from the one nearest the prior pose costs, mm per radian.
    pub prior_mm_per_rad: f32,
    /// The ends' distance over the template's must lie in this range.
    pub scale_range: (f32, f32),
    /// The fit scales the template by the ends' distance (`false`: scale 1).
    pub with_scale: bool,
    /// A turn counts only with at least this many other members on rays.
    pub min_on_rays: usize,
}

/// A segment measured in two members only (`ends`: their template places and measured
/// points) can still turn about the line through them. Each turn (in [`HINGE_STEPS`]) places
/// the other members (`others`, template places); each costs the distance off the nearest
/// of `rays` (at most `gate_mm`: a member no ray passes near costs `gate_mm`), and the turn
/// costs `prior_mm_per_rad` for each radian it is from the turn nearest `prior`. The
/// cheapest turn with at least `min_on_rays` (and one) members on rays is the pose; `None`
/// where no turn puts them there, where the ends are under 20 mm apart, or where their
/// distance is not the template's within `scale_range`.
pub fn hinge_fit(
    ends: [(Vec3, Vec3); 2],
    others: &[Vec3],
    rays: &[Ray],
    prior: &Similarity,
    search: &TurnSearch,
) -> Option<Similarity> {
    let [(ta, pa), (tb, pb)] = ends;
    let (dt, dp) = (tb - ta, pb - pa);
    let (lt, lp) = (dt.length(), dp.length());
    if lt < 20.0 || lp < 20.0 {
        return None;
    }
    let ratio = lp / lt;
    if !(ratio >= search.scale_range.0 && ratio <= search.scale_range.1) {
        return None;
    }
    let scale = if search.with_scale { ratio } else { 1.0 };
    let axis = dp / lp;
    let base = Quat::from_rotation_arc(dt / lt, axis);
    let (tm, pm) = ((ta + tb) * 0.5, (pa + pb) * 0.5);
    let step_rad = core::f32::consts::TAU / HINGE_STEPS as f32;
    let pose = |step: usize| {
        let rotation = Quat::from_axis_angle(axis, step as f32 * step_rad) * base;
        Similarity {
            rotation,
            scale,
            translation: pm - rotation * (tm * scale),
        }
    };
    // Only the rays passing within reach of the segment take part.
    let reach = others
        .iter()
        .map(|t| ((*t - tm) * scale).length())
        .fold(0.0f32, f32::max)
        + search.gate_mm;
    let mut near = [0u16; 256];
    let mut n_near = 0;
    for (k, r) in rays.iter().enumerate().take(near.len()) {
        if r.off_line_mm(pm) < reach {
            near[n_near] = k as u16;
            n_near += 1;
        }
    }
    if n_near == 0 || others.is_empty() {
        return None;
    }
    let mut prior_step = 0;
    let mut prior_cost = f32::INFINITY;
    for step in 0..HINGE_STEPS {
        let fit = pose(step);
        let cost: f32 = others
            .iter()
            .map(|t| fit.apply(*t).distance_squared(prior.apply(*t)))
            .sum();
        if cost < prior_cost {
            (prior_cost, prior_step) = (cost, step);
        }
    }
    let mut best: Option<(f32, usize)> = None;
    for step in 0..HINGE_STEPS {
        let fit = pose(step);
        let mut cost_mm = 0.0;
        let mut on_rays = 0;
        for t in others {
            let q = fit.apply(*t);
            let mut nearest = search.gate_mm;
            for &k in &near[..n_near] {
                if let Some(d) = rays[k as usize].off_ray_mm(q) {
                    nearest = nearest.min(d);
                }
            }
            if nearest < search.gate_mm {
                on_rays += 1;
            }
            cost_mm += nearest;
        }
        let apart = step.abs_diff(prior_step);
        let apart = apart.min(HINGE_STEPS - apart) as f32 * step_rad;
        cost_mm += search.prior_mm_per_rad * apart;
        if on_rays >= search.min_on_rays.max(1) && best.is_none_or(|(c, _)| cost_mm < c) {
            best = Some((cost_mm, step));
        }
    }
    best.map(|(_, step)| pose(step))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_a_known_similarity_from_three_and_more_points() {
        let truth = Similarity {
            rotation: Quat::from_axis_angle(Vec3::new(0.3, -0.8, 0.5).normalize(), 2.4),
            scale: 1.07,
            translation: Vec3::new(120.0, -40.0, 900.0),
        };
        let template = [
            Vec3::new(0.0, 0.0, 0.0),
            Vec3::new(100.0, 10.0, -5.0),
            Vec3::new(20.0, 80.0, 30.0),
            Vec3::new(-30.0, 40.0, 90.0),
        ];
        for n in 3..=4 {
            let pairs = template[..n].iter().map(|a| (*a, truth.apply(*a)));
            let fit = fit_similarity(pairs, true).unwrap();
            assert!((fit.scale - truth.scale).abs() < 1e-4, "{fit:?}");
            for a in &template {
                assert!(
                    fit.apply(*a).distance(truth.apply(*a)) < 0.05,
                    "{n}: {fit:?}"
                );
            }
            // Without scale: the rotation is still found (the points come out 7 % small).
            let pairs = template[..n].iter().map(|a| (*a, truth.apply(*a)));
            let rigid = fit_similarity(pairs, false).unwrap();
            assert_eq!(rigid.scale, 1.0);
            assert!(rigid.rotation.angle_between(truth.rotation) < 1e-3);
        }
    }

    #[test]
    fn too_few_or_collinear_points_have_no_fit() {
        let two = [(Vec3::ZERO, Vec3::ONE), (Vec3::X, Vec3::Y)];
        assert!(fit_similarity(two.iter().copied(), true).is_none());
        let same = [(Vec3::ONE, Vec3::ZERO); 4];
        assert!(fit_similarity(same.iter().copied(), true).is_none());
    }

    #[test]
    fn a_segment_is_found_by_its_shape_among_other_points_and_a_wrong_shape_is_not() {
        let template = [
            Vec3::new(0.0, 0.0, 0.0),
            Vec3::new(120.0, 0.0, 10.0),
            Vec3::new(30.0, 90.0, -20.0),
            Vec3::new(-40.0, 50.0, 80.0),
            Vec3::new(60.0, -70.0, 40.0),
        ];
        let truth = Similarity {
            rotation: Quat::from_axis_angle(Vec3::new(0.2, 1.0, -0.3).normalize(), 0.9),
            scale: 0.95,
            translation: Vec3::new(300.0, 1000.0, -200.0),
        };
        // Four of the five measured (member 2 is not), shuffled among two other points.
        let points = [
            truth.apply(template[3]),
            Vec3::new(350.0, 1060.0, -150.0),
            truth.apply(template[0]),
            truth.apply(template[4]),
            Vec3::new(260.0, 950.0, -260.0),
            truth.apply(template[1]),
        ];
        // The model's places: 60 mm off, all the same way.
        let predicted = template.map(|t| truth.apply(t) + Vec3::new(60.0, 0.0, 0.0));
        let found = match_segment(
            &template,
            &predicted,
            &points,
            8.0,
            0.08,
            10.0,
            150.0,
            (0.8, 1.25),
            &[],
            0.0,
        )
        .unwrap();
        assert_eq!(found.inliers, 4);
        assert_eq!(
            found.points,
            [Some(2), Some(5), None, Some(0), Some(3), None, None, None]
        );
        assert!(
            found
                .fit
                .apply(template[2])
                .distance(truth.apply(template[2]))
                < 0.5
        );
        // Too far from the model's places: none.
        let far = template.map(|t| truth.apply(t) + Vec3::new(400.0, 0.0, 0.0));
        assert!(
            match_segment(
                &template,
                &far,
                &points,
                8.0,
                0.08,
                10.0,
                150.0,
                (0.8, 1.25),
                &[],
                0.0
            )
            .is_none()
        );
        // The same points stretched by half along one axis: no four of them keep the shape
        // (a triple across the stretch may; the refiner asks for four).
        let stretched = points.map(|p| Vec3::new(p.x * 1.5, p.y, p.z));
        let predicted = predicted.map(|p| Vec3::new(p.x * 1.5, p.y, p.z));
        let found = match_segment(
            &template,
            &predicted,
            &stretched,
            8.0,
            0.08,
            10.0,
            150.0,
            (0.8, 1.25),
            &[],
            0.0,
        );
        assert!(found.is_none_or(|f| f.inliers < 4), "{found:?}");
    }

    /// A camera's ray through `p`, its measured depth 200 mm either way.
    fn ray(p: Vec3) -> Ray {
        let camera = Vec3::new(0.0, 1800.0, 2500.0);
        let d = p.distance(camera);
        Ray {
            origin: camera,
            direction: (p - camera) / d,
            near_mm: d - 200.0,
            far_mm: d + 200.0,
        }
    }

    #[test]
    fn a_hinged_segment_turns_to_the_rays_of_its_other_markers_and_only_with_enough_of_them() {
        // A 4-marker template: two ends on the hinge, two others 60 and 90 mm off its line.
        let template = [
            Vec3::new(0.0, 0.0, 0.0),
            Vec3::new(0.0, 200.0, 0.0),
            Vec3::new(60.0, 80.0, 0.0),
            Vec3::new(-40.0, 140.0, 80.0),
        ];
        let truth = Similarity {
            rotation: Quat::from_axis_angle(Vec3::new(1.0, 0.2, -0.4).normalize(), 1.1),
            scale: 1.0,
            translation: Vec3::new(300.0, 1000.0, -200.0),
        };
        let at = template.map(|t| truth.apply(t));
        let ends = [(template[0], at[0]), (template[1], at[1])];
        // The prior: the truth turned 100 degrees about the hinge.
        let turn = Quat::from_axis_angle((at[1] - at[0]).normalize(), 100f32.to_radians());
        let prior = Similarity {
            rotation: turn * truth.rotation,
            translation: at[0] + turn * (truth.translation - at[0]),
            ..truth
        };
        // A ghost ray passing elsewhere takes no part.
        let ghost = ray(Vec3::new(900.0, 300.0, 0.0));
        let rays = [ghost, ray(at[2]), ray(at[3])];
        let hinge = |rays: &[Ray], ends, min_on_rays| {
            let search = TurnSearch {
                gate_mm: 10.0,
                prior_mm_per_rad: 20.0,
                scale_range: (0.8, 1.25),
                with_scale: true,
                min_on_rays,
            };
            hinge_fit(ends, &template[2..], rays, &prior, &search)
        };
        let fit = hinge(&rays, ends, 2).expect("both others lie on rays at the true turn");
        for (t, p) in template.iter().zip(at) {
            // The 3 degree steps leave at most 1.5 degrees: under 3 mm at 90 mm.
            assert!(
                fit.apply(*t).distance(p) < 3.0,
                "{t}: {}",
                fit.apply(*t).distance(p)
            );
        }
        // One of the others on a ray is enough only where one is asked for.
        assert!(hinge(&rays[..2], ends, 2).is_none());
        let one = hinge(&rays[..2], ends, 1).expect("one ray, one asked for");
        assert!(one.apply(template[2]).distance(at[2]) < 3.0);
        // Rays whose measured depths are 400 mm off are none.
        let far = [at[2], at[3]].map(|p| {
            let r = ray(p);
            Ray {
                near_mm: r.near_mm + 400.0,
                far_mm: r.far_mm + 400.0,
                ..r
            }
        });
        assert!(hinge(&far, ends, 1).is_none());
        // Ends 40 % farther apart than the template's: no turn.
        let stretched = [ends[0], (template[1], at[0] + (at[1] - at[0]) * 1.4)];
        assert!(hinge(&rays, stretched, 1).is_none());
    }

    #[test]
    fn rays_on_its_other_members_pick_a_three_point_match_from_its_mirror() {
        // Members 0-2 measured; the triple 0, 1, 3 has the same distances (3 is 2 mirrored
        // across the line 0-1), so a turn of half a circle about that line matches them too.
        let template = [
            Vec3::new(0.0, 0.0, 0.0),
            Vec3::new(100.0, 0.0, 0.0),
            Vec3::new(50.0, 80.0, 0.0),
            Vec3::new(50.0, -80.0, 0.0),
            Vec3::new(20.0, 30.0, 60.0),
        ];
        let truth = Similarity {
            rotation: Quat::from_axis_angle(Vec3::new(0.2, 1.0, 0.1).normalize(), 0.6),
            scale: 1.0,
            translation: Vec3::new(-100.0, 1200.0, 300.0),
        };
        let at = template.map(|t| truth.apply(t));
        let points = [at[0], at[1], at[2]];
        // The model turned it 150 degrees about the line 0-1: nearer the mirror match.
        let turn = Quat::from_axis_angle((at[1] - at[0]).normalize(), 150f32.to_radians());
        let predicted = at.map(|p| at[0] + turn * (p - at[0]));
        let rays = [at[3], at[4]].map(ray);
        let run = |rays: &[Ray]| {
            match_segment(
                &template,
                &predicted,
                &points,
                8.0,
                0.08,
                10.0,
                400.0,
                (0.8, 1.25),
                rays,
                15.0,
            )
            .expect("a triple matches")
        };
        let plain = run(&[]);
        assert_eq!(plain.points[3], Some(2), "{plain:?}");
        let with_rays = run(&rays);
        assert_eq!(
            &with_rays.points[..5],
            &[Some(0), Some(1), Some(2), None, None],
            "{with_rays:?}"
        );
        assert_eq!((with_rays.inliers, with_rays.rays_hit), (3, 2));
        for (t, p) in template.iter().zip(at) {
            assert!(with_rays.fit.apply(*t).distance(p) < 0.1);
        }
    }
}
