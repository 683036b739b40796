//! Refinement of the model's markers and joints with the cameras' rays (not in the paper).
//!
//! A D415 places a marker precisely across its view (the IR blob's centroid, a fraction of a
//! pixel) and poorly along it (the depth error, 30 mm and more at 1.5 m, growing with the
//! square of the distance). Each single-camera point of the raw cloud is therefore a precise
//! *ray* from its camera's centre with a noisy distance along it. Where two cameras saw one
//! marker their two rays pass within a few millimetres of each other, and the point where
//! they meet is the marker, to the precision of the rays rather than of the depth:
//!
//! 0. **Smooth the model** (`model_filter_alpha`): over the frame sets that follow one
//!    another, each of the model's markers and joints is followed by an alpha-beta filter
//!    (constant velocity, so a steady move is followed without lag), which halves the
//!    model's jitter from one set to the next; a place more than `model_filter_reset_mm`
//!    from the filter's prediction starts that point's filter again. The steps below label
//!    and fit against these places.
//! 1. **Triangulate**: for every pair of single-camera points of different cameras, the
//!    closest approach of their rays; a pair whose rays pass within `ray_gate_mm` and whose
//!    meeting point lies within `depth_gate_sigmas` depth standard deviations of both
//!    measured distances is a candidate; candidates are taken closest-first, each point once.
//!    A single-camera point left over whose depth error is at most
//!    `single_camera_sigma_max_mm` (a camera within 1.64 m at the default: a subject near the edge
//!    of the volume, where the cameras on either side no longer see it) joins them as a
//!    measured marker of its own; those that no marker takes in steps 2-6 are rays again
//!    for the steps after.
//! 2. **Label**: the model's predicted markers and the triangulated points are paired
//!    cheapest-first within `label_gate_mm` of each other (each once); a labelled marker
//!    takes its triangulated position. The cost of a pairing is its distance plus
//!    `visibility_weight_mm` times `-ln(P_a P_b + visibility_floor)`, where `P_c` is how
//!    often camera `c` sees that marker from where it stands relative to the body's facing
//!    (the [`VISIBILITY`] table, counted on the training split): a toe marker is not paired
//!    with a point two cameras behind the body saw.
//! 3. **Carry**: every other marker and every joint moves by a weighted mean of the labelled
//!    markers' displacements from their predicted places (Gaussian weights of scale
//!    `field_scale_mm` on the body's own distances, [`MARKER_MARKER_MM`] and
//!    [`JOINT_MARKER_MM`], counted on the training split; shrunk towards no move by
//!    `field_shrink` where few labelled markers are near), so a limb the model placed a few
//!    centimetres off follows the markers measured on it.
//! 4. Steps 2-3 run `rounds` times, each round labelling against the previous round's
//!    markers.
//! 5. **Track** (when the caller says this frame set follows the last one it refined): before
//!    step 2, a marker that was measured in the last frame set keeps its label on the
//!    triangulated point within `track_gate_mm` of where its last two frame sets put it
//!    (moving on at the same velocity); after step 4, such a marker that no two cameras saw
//!    now but one camera did takes the point of that camera's ray nearest that place (within
//!    `ray_track_gate_mm` of the ray), its distance along the ray weighed between the
//!    prediction (`track_sigma_mm`) and the measured depth.
//! 6. **Match segments** (`segment_match_min`): each body segment ([`MARKER_SEGMENT`]) is
//!    matched by shape to the triangulated points near its markers (`segment.rs`); its
//!    markers on unused single-camera rays count too (`segment_match_ray_gate_mm`), and a
//!    match of enough markers (or of three with `segment_match_ray_min` more on rays)
//!    relabels them.
//! 7. **Fit segments** (`segment_min_markers`): a segment with three or more measured
//!    markers takes its template ([`MARKER_TEMPLATE_MM`]) by a similarity fit, which
//!    places its other markers and the joints fixed on it ([`SEGMENT_JOINTS`]); a marker
//!    far off its fitted place loses its label. Ray tracking runs before this step
//!    (`segment_rays`), so its markers count as measured. A fit takes the markers measured
//!    on one camera's ray (near single-camera points, ray-tracked markers) as rays, not
//!    points (`segment_fit_ray_rounds`): each round moves them along their rays to their
//!    places in the last fit (weighed against the measured distance) and fits again, so
//!    their depth errors do not fail the fit, and the fit leaves them on their rays.
//!    A segment measured in one or two markers is completed with the single-camera rays
//!    passing near its other markers' places (`segment_ray_gate_mm`) and fitted when that
//!    makes three; one measured in exactly two is first turned about them to the turn that
//!    puts its other markers on rays (`segment_hinge_gate_mm`, [`segment::hinge_fit`]), and
//!    completed there.
//! 8. **Keep shapes** (`segment_rigidify`): a segment not fitted takes its template fitted
//!    to where the model and the field put its markers.
//! 9. **Joints follow** (`segment_joint_field`): joints no fit placed move with the fitted
//!    joints. A joint the fits place is their places weighed by how loosely it sits on
//!    each segment ([`SEGMENT_JOINTS`]' spreads) with where the model and the field put it
//!    (`joint_model_sigma_mm`; `joint_model_sigma_lost_mm`, nearer, while a camera is
//!    lost): the spine's joints, 20-24 mm loose on the pelvis and the chest, take both.
//! 10. **Again** (`segment_passes`): the markers still unlabelled are paired with the
//!     points left, near their places now, and steps 7-9 run again.
//!
//! With `segment_hold`, a segment fitted in the last frame set and not now, but measured in
//! some markers, takes the last fit's turn moved onto them in step 8 (and 7's rays).
//!
//! 11. **Learn the subject** (`subject_min_markers`): a segment fitted with three or more
//!     markers on two cameras' points teaches its template where this subject's markers
//!     sit (each one's place in the fit, averaged over the fits), so later fits, shape
//!     matches and placed markers use the subject's own shape rather than the training
//!     split's mean. [`Refiner::forget_subject`] starts again (a new subject);
//!     [`Refiner::subject`] and [`Refiner::set_subject`] keep it from one session to the
//!     next ([`SubjectCalibration`], checked before use: a performer's saved calibration).
//!
//! 12. **Filter the limbs** (`limb_filter_process_mm`): each elbow, wrist, knee, ankle and
//!     toe joint's place relative to the shoulder or hip joint its limb hangs from
//!     ([`LIMB_JOINTS`]) is filtered over the frame sets that follow one another (a
//!     constant-velocity Kalman filter), a place a segment fit gave weighed more than one
//!     the model and the field gave, and such a guess the more the labelled markers near
//!     it on the body moved it, and a move the constant velocity does not explain is
//!     taken at once (`limb_filter_maneuver_gate`): an unmeasured limb no longer jumps with
//!     the model's guess from one frame set to the next. The markers are not filtered.
//!
//! 13. **Judge** each joint and marker: its evidence cell is what placed it (for a marker,
//!     two cameras' rays, one camera's ray, its segment's fit, or only the model and the
//!     field: [`Placement`]; for a joint, how many segment fits), how much the labelled
//!     markers near it on the body weigh ([`EVIDENCE_WEIGHT_EDGES`]), how many markers
//!     the whole frame set labelled ([`EVIDENCE_LABELLED_EDGES`]) and how many cameras are
//!     lost (`camera_lost_sets`: none, one, two or more), and its confidence
//!     ([`Refiner::joint_confidence`], [`Refiner::marker_confidence`]) the share of the
//!     training split's joints or markers in that cell that ended within 50 mm of the truth
//!     ([`JOINT_CONFIDENCE`], [`MARKER_CONFIDENCE`], counted by `democap-eval
//!     confidence-tables` for the default settings and the shipped model).
//!
//! The parameters were chosen on the Bandai val split with the shipped model
//! (model/README.md, "Refinement with the cameras' rays"); it takes buffers from the caller
//! and allocates nothing.
//!
//! **The rig's rate.** The settings counted in frame sets (step 0's gains, step 12's random
//! change per set, `camera_lost_sets`) were chosen for sets 1/30 s apart
//! ([`REFERENCE_RATE_HZ`]). Told the rig's rate ([`Refiner::set_frame_rate_hz`]: the box
//! tells it its cameras' mode, 90 Hz say), the refinement converts them to the same filters
//! and the same time in seconds ([`RefineConfig::at_rate`], [`alpha_beta_at`]); at 30 Hz they
//! are the configured values bit for bit.

use glam::Vec3;
use heapless::Vec as HVec;

use crate::body::{JOINT_COUNT, KEYPOINT_COUNT, MARKER_COUNT, joint};
use crate::fuse::CloudPoint;
use crate::math::{exp, sqrt};

mod confidence;
mod segment;
mod tables;
pub use confidence::{COUNTED_ON_MODEL_SHA256, JOINT_CONFIDENCE, MARKER_CONFIDENCE};
pub use segment::{SegmentJoint, Similarity, fit_similarity};
pub use tables::{
    JOINT_MARKER_MM, MARKER_MARKER_MM, MARKER_SEGMENT, MARKER_TEMPLATE_MM, SEGMENT_JOINTS,
    VISIBILITY, YAW_BINS,
};

/// Camera ids a cloud point's mask can name.
pub const MAX_CAMERAS: usize = 8;
/// Triangulation candidates kept per frame set (more are counted and left out).
pub const MAX_PAIR_CANDIDATES: usize = 4096;
/// Triangulated points kept per frame set.
pub const MAX_TRIANGULATED: usize = 128;
/// Most single-camera rays one segment's shape match looks at.
const MATCH_RAYS: usize = 32;

/// The refinement's settings (`[refine]` in `democap run`'s config file, every key optional:
/// the defaults are the ones chosen on val).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RefineConfig {
    /// Two rays closer than this at their closest approach may be one marker, mm.
    pub ray_gate_mm: f32,
    /// The depth error model: standard deviation `at_1m * (distance in m)^2 + floor`, mm.
    pub depth_sigma_at_1m_mm: f32,
    pub depth_sigma_floor_mm: f32,
    /// The meeting point must lie within this many standard deviations of each measured
    /// distance along its ray.
    pub depth_gate_sigmas: f32,
    /// A predicted marker and a triangulated point farther apart than this are not paired, mm.
    pub label_gate_mm: f32,
    /// Scale of the Gaussian weights of the displacement field, mm.
    pub field_scale_mm: f32,
    /// Added to the field's weight sum: the move falls towards zero where the labelled
    /// markers near a point weigh less than this.
    pub field_shrink: f32,
    /// Rounds of labelling and carrying.
    pub rounds: u8,
    /// Weight of the visibility prior in a pairing's cost, mm per unit of `-ln P` (0: off).
    pub visibility_weight_mm: f32,
    /// Added to the product of the two cameras' visibilities before the logarithm.
    pub visibility_floor: f32,
    /// A tracked marker keeps its label on a triangulated point this close to where its
    /// motion puts it, mm.
    pub track_gate_mm: f32,
    /// A tracked marker takes a single camera's ray passing this close to where its motion
    /// puts it, mm.
    pub ray_track_gate_mm: f32,
    /// How far a tracked marker's motion may be off, standard deviation, mm.
    pub track_sigma_mm: f32,
    /// A segment with at least this many measured markers (three at least) is fitted with
    /// its template (0: off, and so are the steps after it); its other markers and its
    /// joints take their places in the fit.
    pub segment_min_markers: u8,
    /// A segment fit with a measured marker farther than this from its template place drops
    /// that marker (its label, or its ray) and is made again without it (once), mm.
    pub segment_residual_mm: f32,
    /// Joints that stray more than this from their place in a segment's template (RMS on
    /// the training split, [`SEGMENT_JOINTS`]) are not placed by its fit, mm.
    pub segment_joint_spread_mm: f32,
    /// The fit scales the template too (the subject's size).
    pub segment_scale: bool,
    /// Markers ray tracking placed on one camera's ray count as measured in the fits (ray
    /// tracking then runs before the fits, not after).
    pub segment_rays: bool,
    /// A segment not fitted to measured markers takes its template fitted to where the model
    /// and the field put its markers (the model's markers of one segment do not keep its
    /// shape); its measured markers stay.
    pub segment_rigidify: bool,
    /// The joints no segment fit placed move with the ones it placed (weights as the field's
    /// on the joints' distances in the model's pose).
    pub segment_joint_field: bool,
    /// `field_shrink` for the joints' field of the labelled markers' displacements.
    pub joint_field_shrink: f32,
    /// A segment measured in one or two markers takes single-camera rays passing this close
    /// to its other markers' places in its template fit to the model's, and is fitted when
    /// that makes three (0: off), mm.
    pub segment_ray_gate_mm: f32,
    /// How far such a place may be off along the ray, standard deviation, mm.
    pub segment_ray_sigma_mm: f32,
    /// Every marker of a fit with rays lies this close to its fitted place, mm.
    pub segment_ray_residual_mm: f32,
    /// Segments are matched to the triangulated points by shape before they are fitted: a
    /// match of at least this many markers relabels them (0: off).
    pub segment_match_min: u8,
    /// Two distances agree within this plus `segment_match_share` (a fraction) of the
    /// distance, mm.
    pub segment_match_tolerance_mm: f32,
    pub segment_match_share: f32,
    /// A match whose members lie farther than this from where the model put them (mean) is
    /// none; points this near a member's place are its candidates, mm.
    pub segment_match_gate_mm: f32,
    /// Passes of labelling and segment fitting (1: one); each pass after the first keeps
    /// the labels, pairs the unlabelled markers with the points left within
    /// `segment_pass_gate_mm` of their places, and fits the segments again.
    pub segment_passes: u8,
    pub segment_pass_gate_mm: f32,
    /// A segment fitted in the last frame set (that this one follows) and not now, but
    /// measured in some markers, takes that fit's turn and scale moved onto them for its
    /// other markers' places (steps 8-9), instead of the template fitted to the model's.
    pub segment_hold: bool,
    /// A segment measured in exactly two markers turns about the line through them to the
    /// turn that puts most of its other markers on single-camera rays passing within this
    /// ([`segment::hinge_fit`]); that pose, not the template fit to the model's markers, is
    /// where ray completion looks for their rays, within this gate too (0: off), mm.
    pub segment_hinge_gate_mm: f32,
    /// What a turn away from the one nearest the prior pose costs, mm per radian.
    pub segment_hinge_prior_mm_per_rad: f32,
    /// A shape match counts its markers within this of a single-camera ray as explained
    /// too (the most explained wins; 0: off), mm.
    pub segment_match_ray_gate_mm: f32,
    /// A match of three markers relabels them too where this many others lie on rays (0:
    /// never).
    pub segment_match_ray_min: u8,
    /// `segment_ray_sigma_mm` for the markers placed on rays near a turned pose.
    pub segment_hinge_sigma_mm: f32,
    /// The turn must put at least this many (and one) of the other markers on rays.
    pub segment_hinge_min_rays: u8,
    /// A single-camera point no pair took whose depth error (standard deviation) is at
    /// most this joins the triangulated points as one measured marker (0: off), mm.
    pub single_camera_sigma_max_mm: f32,
    /// **A lost camera** (step 1): when a camera of the rig (every camera that has had a
    /// centre in some frame set) has given no cloud point of its own (seen by it alone) for
    /// this many frame sets in a row (0: never), the near single-camera
    /// points' cap is `single_camera_sigma_max_lost_mm` instead: the side of the body
    /// that camera saw is now seen by one camera, and the tracks from two no longer come.
    /// A camera missing from a few sets (a late frame) does not count. Counted at 30 Hz: at
    /// another rig rate, as many sets as make the same time ([`RefineConfig::at_rate`]).
    pub camera_lost_sets: u16,
    /// The cap on a near single-camera point's depth error while a camera is lost, mm (0:
    /// no single-camera points then).
    pub single_camera_sigma_max_lost_mm: f32,
    /// Rounds of each segment fit that take its markers measured on one camera's ray (near
    /// single-camera points; with `segment_rays`, ray-tracked markers) as rays, not points:
    /// each round moves them along their rays to their places in the last fit and fits
    /// again, each moved between its place and its measured distance by their errors
    /// (`segment_fit_ray_sigma_mm`; the depth error of a near point, tracking's for a
    /// ray-tracked marker: `track_sigma_mm` weighed with the depth error). Such a marker's
    /// residual is then its distance from its ray's point there, and a place more than
    /// `depth_gate_sigmas` of those errors from that distance fails (0: they are points).
    pub segment_fit_ray_rounds: u8,
    /// How far a fit's place may be off along such a ray, standard deviation, mm.
    pub segment_fit_ray_sigma_mm: f32,
    /// **Subject calibration**: a fit with this many of its segment's markers measured by
    /// two cameras (or all, for a segment of fewer) teaches the segment's template where
    /// this subject's markers sit on it: each such marker's place in the fit, averaged over
    /// the fits so far (0: off; the training split's template only).
    pub subject_min_markers: u8,
    /// The training split's template counts as this many fits in that average.
    pub subject_prior_fits: f32,
    /// The average runs over at most this many fits (each later one weighs 1 / (this + 1 +
    /// `subject_prior_fits`)), so a new subject is followed.
    pub subject_max_fits: u16,
    /// A joint the fits place is their places weighed by the inverse squares of their
    /// spreads ([`SegmentJoint::spread_mm`]) together with its place before them (the
    /// model's, moved by the field), weighed as an error of this (0: the fits' places
    /// alone), mm.
    pub joint_model_sigma_mm: f32,
    /// The same while a camera is lost (`camera_lost_sets`), mm: smaller, so the model's
    /// place weighs more, since the fits then rest on fewer markers measured by two
    /// cameras and on one camera's points from further off (chosen on val).
    pub joint_model_sigma_lost_mm: f32,
    /// **Limb filter** (step 12): the random change, from one frame set to the next, of a
    /// limb joint's motion relative to its shoulder or hip joint (a constant-velocity
    /// Kalman filter's process noise per frame set, chosen at the rig's 30 Hz, and at another
    /// rate the same random acceleration, [`RefineConfig::at_rate`]; 0: off), mm. Faster
    /// moves are taken by `limb_filter_maneuver_gate`.
    pub limb_filter_process_mm: f32,
    /// How far off a limb joint a segment fit placed is taken to be (with its spread on
    /// the segment, [`SegmentJoint::spread_mm`]), standard deviation, mm.
    pub limb_filter_fitted_sigma_mm: f32,
    /// How far off a limb joint no fit placed (the model's, moved by the field) is taken
    /// to be with no labelled marker near it on the body, standard deviation, mm.
    pub limb_filter_unfitted_sigma_mm: f32,
    /// Each labelled marker near such a joint on the body (its Gaussian weight in the
    /// field on the body's distances, [`JOINT_MARKER_MM`]) divides that variance by one
    /// more times this: a guess the measured markers moved is trusted more (0: the same
    /// for all).
    pub limb_filter_marker_weight: f32,
    /// A place more than this many standard deviations from the filter's prediction (per
    /// axis) is a move the constant velocity does not explain: the prediction's variance
    /// is raised to what the place says, so the filter takes it at once instead of
    /// lagging behind (0: never).
    pub limb_filter_maneuver_gate: f32,
    /// **Smooth the model** (step 0): over the frame sets that follow one another, each of
    /// the model's markers and joints is followed by an alpha-beta filter (constant
    /// velocity): the place taken is the prediction moved by this share of the way to the
    /// model's place (1: the model's place, off), chosen at the rig's 30 Hz; at another rate
    /// both gains are those of the filter whose error dies away as fast in seconds
    /// ([`alpha_beta_at`]).
    pub model_filter_alpha: f32,
    /// The share of that step's miss the velocity per frame set takes (0: none).
    pub model_filter_beta: f32,
    /// A model's place this far from the prediction starts that point's filter again (a
    /// jump the constant velocity cannot follow), mm.
    pub model_filter_reset_mm: f32,
}

impl Default for RefineConfig {
    fn default() -> Self {
        Self {
            ray_gate_mm: 5.0,
            depth_sigma_at_1m_mm: 16.7,
            depth_sigma_floor_mm: 5.0,
            depth_gate_sigmas: 3.0,
            label_gate_mm: 120.0,
            field_scale_mm: 100.0,
            field_shrink: 0.3,
            rounds: 2,
            visibility_weight_mm: 20.0,
            visibility_floor: 1e-3,
            track_gate_mm: 50.0,
            ray_track_gate_mm: 15.0,
            track_sigma_mm: 10.0,
            segment_min_markers: 3,
            segment_residual_mm: 10.0,
            segment_joint_spread_mm: 30.0,
            segment_scale: true,
            segment_rays: true,
            segment_rigidify: true,
            segment_joint_field: true,
            joint_field_shrink: 1.0,
            segment_ray_gate_mm: 50.0,
            segment_ray_sigma_mm: 40.0,
            segment_ray_residual_mm: 10.0,
            segment_match_min: 4,
            segment_match_tolerance_mm: 15.0,
            segment_match_share: 0.12,
            segment_match_gate_mm: 150.0,
            segment_passes: 2,
            segment_pass_gate_mm: 80.0,
            segment_hold: true,
            segment_hinge_gate_mm: 10.0,
            segment_hinge_prior_mm_per_rad: 20.0,
            segment_match_ray_gate_mm: 15.0,
            segment_match_ray_min: 2,
            segment_hinge_sigma_mm: 10.0,
            segment_hinge_min_rays: 2,
            single_camera_sigma_max_mm: 50.0,
            camera_lost_sets: 10,
            single_camera_sigma_max_lost_mm: 100.0,
            segment_fit_ray_rounds: 5,
            segment_fit_ray_sigma_mm: 5.0,
            subject_min_markers: 3,
            subject_prior_fits: 1.0,
            subject_max_fits: 50,
            joint_model_sigma_mm: 40.0,
            joint_model_sigma_lost_mm: 10.0,
            limb_filter_process_mm: 10.0,
            limb_filter_fitted_sigma_mm: 5.0,
            limb_filter_unfitted_sigma_mm: 100.0,
            limb_filter_marker_weight: 8.0,
            limb_filter_maneuver_gate: 2.5,
            model_filter_alpha: 0.7,
            model_filter_beta: 0.3,
            model_filter_reset_mm: 500.0,
        }
    }
}

/// A configuration value that cannot work, named.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RefineConfigError {
    NotPositive(&'static str),
    /// The setting, and the range it must lie in.
    OutOfRange(&'static str, &'static str),
    /// A rig frame rate the refinement cannot count sets at ([`Refiner::set_frame_rate_hz`]), Hz.
    FrameRate(f32),
}

impl core::fmt::Display for RefineConfigError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::NotPositive(name) => write!(f, "refine.{name} must be a positive number"),
            Self::OutOfRange(name, range) => write!(f, "refine.{name} must be {range}"),
            Self::FrameRate(hz) => write!(
                f,
                "the rig's frame rate {hz} Hz: the refinement needs one above 0 and at most \
                 {MAX_FRAME_RATE_HZ} Hz"
            ),
        }
    }
}

impl RefineConfig {
    pub fn validate(&self) -> Result<(), RefineConfigError> {
        let positive = [
            ("ray_gate_mm", self.ray_gate_mm),
            ("depth_sigma_floor_mm", self.depth_sigma_floor_mm),
            ("depth_gate_sigmas", self.depth_gate_sigmas),
            ("label_gate_mm", self.label_gate_mm),
            ("field_scale_mm", self.field_scale_mm),
            ("track_gate_mm", self.track_gate_mm),
            ("ray_track_gate_mm", self.ray_track_gate_mm),
            ("track_sigma_mm", self.track_sigma_mm),
            ("segment_residual_mm", self.segment_residual_mm),
            ("segment_joint_spread_mm", self.segment_joint_spread_mm),
            (
                "segment_match_tolerance_mm",
                self.segment_match_tolerance_mm,
            ),
            ("segment_match_gate_mm", self.segment_match_gate_mm),
            ("segment_ray_sigma_mm", self.segment_ray_sigma_mm),
            ("segment_ray_residual_mm", self.segment_ray_residual_mm),
            ("segment_pass_gate_mm", self.segment_pass_gate_mm),
            ("segment_hinge_sigma_mm", self.segment_hinge_sigma_mm),
            ("segment_fit_ray_sigma_mm", self.segment_fit_ray_sigma_mm),
            ("subject_prior_fits", self.subject_prior_fits),
            (
                "limb_filter_fitted_sigma_mm",
                self.limb_filter_fitted_sigma_mm,
            ),
            (
                "limb_filter_unfitted_sigma_mm",
                self.limb_filter_unfitted_sigma_mm,
            ),
            ("model_filter_alpha", self.model_filter_alpha),
            ("model_filter_reset_mm", self.model_filter_reset_mm),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(RefineConfigError::NotPositive(name));
            }
        }
        if !(self.depth_sigma_at_1m_mm.is_finite() && self.depth_sigma_at_1m_mm >= 0.0) {
            return Err(RefineConfigError::NotPositive("depth_sigma_at_1m_mm"));
        }
        if !(self.field_shrink.is_finite() && self.field_shrink >= 0.0) {
            return Err(RefineConfigError::NotPositive("field_shrink"));
        }
        let non_negative = [
            ("joint_field_shrink", self.joint_field_shrink),
            ("segment_ray_gate_mm", self.segment_ray_gate_mm),
            ("segment_match_share", self.segment_match_share),
            ("segment_hinge_gate_mm", self.segment_hinge_gate_mm),
            ("segment_match_ray_gate_mm", self.segment_match_ray_gate_mm),
            (
                "segment_hinge_prior_mm_per_rad",
                self.segment_hinge_prior_mm_per_rad,
            ),
            (
                "single_camera_sigma_max_mm",
                self.single_camera_sigma_max_mm,
            ),
            (
                "single_camera_sigma_max_lost_mm",
                self.single_camera_sigma_max_lost_mm,
            ),
            ("joint_model_sigma_mm", self.joint_model_sigma_mm),
            ("joint_model_sigma_lost_mm", self.joint_model_sigma_lost_mm),
            ("limb_filter_process_mm", self.limb_filter_process_mm),
            ("limb_filter_marker_weight", self.limb_filter_marker_weight),
            ("limb_filter_maneuver_gate", self.limb_filter_maneuver_gate),
            ("model_filter_beta", self.model_filter_beta),
        ];
        for (name, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return Err(RefineConfigError::NotPositive(name));
            }
        }
        if !(self.visibility_weight_mm.is_finite() && self.visibility_weight_mm >= 0.0) {
            return Err(RefineConfigError::NotPositive("visibility_weight_mm"));
        }
        if !(self.visibility_floor.is_finite() && self.visibility_floor > 0.0) {
            return Err(RefineConfigError::NotPositive("visibility_floor"));
        }
        if self.subject_max_fits == 0 {
            return Err(RefineConfigError::NotPositive("subject_max_fits"));
        }
        // An alpha-beta filter follows a constant velocity without growing only with
        // 0 < alpha <= 1 and 0 <= beta < 4 - 2 alpha.
        if self.model_filter_alpha > 1.0 {
            return Err(RefineConfigError::OutOfRange(
                "model_filter_alpha",
                "at most 1 (1: the model's places unfiltered)",
            ));
        }
        if self.model_filter_beta >= 4.0 - 2.0 * self.model_filter_alpha {
            return Err(RefineConfigError::OutOfRange(
                "model_filter_beta",
                "under 4 - 2 * model_filter_alpha (the filter would grow without bound)",
            ));
        }
        Ok(())
    }

    /// The settings counted in frame sets, for a rig running at `frame_rate_hz`: the same
    /// in seconds as the configured ones, chosen at [`REFERENCE_RATE_HZ`] (there they are
    /// returned as they are, bit for bit). `frame_rate_hz` must be positive and finite
    /// ([`Refiner::set_frame_rate_hz`] checks it).
    pub fn at_rate(&self, frame_rate_hz: f32) -> RatedSettings {
        let same = RatedSettings {
            model_filter_alpha: self.model_filter_alpha,
            model_filter_beta: self.model_filter_beta,
            limb_filter_process_mm: self.limb_filter_process_mm,
            limb_velocity_prior_mm2: LIMB_VELOCITY_PRIOR_MM2,
            camera_lost_sets: self.camera_lost_sets,
        };
        if frame_rate_hz == REFERENCE_RATE_HZ || !(frame_rate_hz.is_finite() && frame_rate_hz > 0.0)
        {
            return same;
        }
        // The sets' interval in the reference rate's.
        let ratio = REFERENCE_RATE_HZ / frame_rate_hz;
        let (model_filter_alpha, model_filter_beta) =
            alpha_beta_at(self.model_filter_alpha, self.model_filter_beta, ratio);
        // The limb filter's state moves in mm per frame set, and its process noise is a
        // random acceleration: per set it is that acceleration times the interval squared.
        let ratio2 = ratio * ratio;
        let sets = libm::round(f64::from(self.camera_lost_sets) / f64::from(ratio));
        RatedSettings {
            model_filter_alpha,
            model_filter_beta,
            limb_filter_process_mm: self.limb_filter_process_mm * ratio2,
            limb_velocity_prior_mm2: LIMB_VELOCITY_PRIOR_MM2 * ratio2,
            camera_lost_sets: if self.camera_lost_sets == 0 {
                0
            } else {
                sets.clamp(1.0, f64::from(u16::MAX)) as u16
            },
        }
    }
}

/// The frame rate the settings counted in frame sets were chosen at: the simulated rig's and
/// the datasets' (model/README.md, "Refinement with the cameras' rays"), Hz.
pub const REFERENCE_RATE_HZ: f32 = 30.0;

/// The settings counted in frame sets, at the rig's rate ([`RefineConfig::at_rate`]). The
/// others are distances or counts of fits and are the same at every rate: the gates, sized
/// for a motion between sets 1/30 s apart, are wider than a faster rig needs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RatedSettings {
    /// Step 0's gains: the filter whose error dies away as fast in seconds.
    pub model_filter_alpha: f32,
    pub model_filter_beta: f32,
    /// Step 12's random change of a limb's motion per frame set: the same random
    /// acceleration, mm.
    pub limb_filter_process_mm: f32,
    /// Step 12's variance of a new track's motion per frame set, mm^2.
    pub limb_velocity_prior_mm2: f32,
    /// As many frame sets as make the reference rate's `camera_lost_sets` in seconds (at
    /// least one; 0: never).
    pub camera_lost_sets: u16,
}

/// An alpha-beta filter's gains chosen for frame sets `1 / REFERENCE_RATE_HZ` apart, for sets
/// `interval_ratio` times that apart: the gains whose error dies away the same in seconds.
/// The filter's error moves by the matrix `[[1 - a, 1 - a], [-b, 1 - b]]` each set, whose
/// eigenvalues (poles) are the roots of `z^2 - (2 - a - b) z + (1 - a)`; each pole `p` is
/// taken to `p^interval_ratio` (a complex pair `r e^(+-i w)` to `r^k e^(+-i k w)`, a negative
/// one to `-|p|^k`) and the gains are read back from the new roots. `alpha` 1 (the filter
/// off) stays 1.
pub fn alpha_beta_at(alpha: f32, beta: f32, interval_ratio: f32) -> (f32, f32) {
    if alpha >= 1.0
        || interval_ratio == 1.0
        || !(interval_ratio.is_finite() && interval_ratio > 0.0)
    {
        return (alpha, beta);
    }
    let (a, b, k) = (f64::from(alpha), f64::from(beta), f64::from(interval_ratio));
    let trace = 2.0 - a - b;
    let det = 1.0 - a;
    let disc = trace * trace - 4.0 * det;
    let pow = |p: f64| {
        if p < 0.0 {
            -libm::pow(-p, k)
        } else {
            libm::pow(p, k)
        }
    };
    let (trace_k, det_k) = if disc < 0.0 {
        let r = libm::sqrt(det);
        let w = libm::acos((trace / (2.0 * r)).clamp(-1.0, 1.0));
        let r_k = libm::pow(r, k);
        (2.0 * r_k * libm::cos(k * w), r_k * r_k)
    } else {
        let root = libm::sqrt(disc);
        let (p1, p2) = (pow((trace + root) / 2.0), pow((trace - root) / 2.0));
        (p1 + p2, p1 * p2)
    };
    let alpha_k = 1.0 - det_k;
    let beta_k = 2.0 - alpha_k - trace_k;
    (alpha_k as f32, beta_k.max(0.0) as f32)
}

/// What one refinement did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RefineStats {
    /// Markers placed by two cameras' rays.
    pub triangulated: u16,
    /// Single-camera points near enough their camera to stand as measured markers beside
    /// them (`single_camera_sigma_max_mm`).
    pub single_camera: u16,
    /// Of both, paired with a predicted marker (tracked ones included).
    pub labelled: u16,
    /// Of the labelled, those on a near single-camera point.
    pub labelled_single_camera: u16,
    /// Of the labelled, kept from the last frame set by tracking.
    pub tracked: u16,
    /// Markers placed on one camera's ray by tracking.
    pub ray_tracked: u16,
    /// Segments fitted with their templates.
    pub segments: u16,
    /// Labels dropped by a segment fit.
    pub segment_dropped: u16,
    /// Segments matched by shape (their markers relabelled).
    pub segments_matched: u16,
    /// Segments fitted with single-camera rays completing them.
    pub segments_with_rays: u16,
    /// Segments whose fit taught the subject's template (`subject_min_markers`).
    pub subject_taught: u16,
    /// Triangulation candidates or points left out for lack of room.
    pub overflowed: u32,
    /// How many cameras of the rig have given no point of their own for
    /// `camera_lost_sets` frame sets ([`Self::camera_lost`]: any).
    pub cameras_lost: u8,
}

impl RefineStats {
    /// A camera of the rig has given no point of its own for `camera_lost_sets` frame sets.
    pub fn camera_lost(&self) -> bool {
        self.cameras_lost > 0
    }
}

/// A measured marker: the meeting point of two cameras' rays, or a single camera's point
/// near enough it (`camera_mask` then has one bit).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Triangulated {
    pub position_world_mm: Vec3,
    pub camera_mask: u8,
}

#[derive(Clone, Copy, Debug)]
struct Candidate {
    ray_distance_mm: f32,
    a: u16,
    b: u16,
}

#[derive(Clone, Copy, Debug)]
struct Pairing {
    cost_mm: f32,
    marker: u8,
    point: u8,
}

/// The refiner's working memory (about 90 KB: box it), reused every frame set.
#[derive(Debug)]
pub struct Refiner {
    pub config: RefineConfig,
    candidates: HVec<Candidate, MAX_PAIR_CANDIDATES>,
    used: [bool; crate::fuse::MAX_CLOUD_POINTS],
    triangulated: HVec<Triangulated, MAX_TRIANGULATED>,
    pairings: HVec<Pairing, { MARKER_COUNT * MAX_TRIANGULATED }>,
    predicted: [Vec3; MARKER_COUNT],
    /// Per marker: the triangulated point it was labelled with, after [`Self::refine`].
    label: [Option<u8>; MARKER_COUNT],
    /// Per camera id: the [`VISIBILITY`] column of the camera's direction from the body.
    yaw_bin: [Option<u8>; MAX_CAMERAS],
    /// Labels kept by tracking in this call (the rounds do not change them).
    fixed: [bool; MARKER_COUNT],
    /// Per marker: the camera mask of the single-camera point it was placed on by tracking.
    ray_mask: [u8; MARKER_COUNT],
    /// The single-camera rays of the cloud's unused points (hinge search).
    rays: HVec<segment::Ray, { crate::fuse::MAX_CLOUD_POINTS }>,
    /// Per segment: its fit in the last frame set.
    last_fit: [Option<Similarity>; JOINT_COUNT],
    /// The last two refined frame sets' markers and which of them were measured.
    last: [Vec3; MARKER_COUNT],
    last_measured: [bool; MARKER_COUNT],
    before: [Vec3; MARKER_COUNT],
    before_measured: [bool; MARKER_COUNT],
    /// Triangulated points from `first_single` on are single-camera points
    /// (`single_camera_sigma_max_mm`), `single_cloud[k]` the cloud index of point `k`.
    first_single: usize,
    single_cloud: [u16; MAX_TRIANGULATED],
    /// The single-camera points left unlabelled have been handed back to the ray steps.
    singles_released: bool,
    /// Per camera id: the frame sets in a row in which that camera of the rig gave no
    /// cloud point of its own (`camera_lost_sets`).
    camera_silent_sets: [u16; MAX_CAMERAS],
    /// The rig: the cameras that have had a centre in some frame set so far (a lost camera
    /// gives no frame, so no centre, in the sets it misses).
    rig_cameras: u8,
    /// How many cameras of the rig have been silent for `camera_lost_sets` sets.
    cameras_lost: u8,
    /// Per marker: its place in its segment's template for this subject (the training
    /// split's [`MARKER_TEMPLATE_MM`] until fits teach it; `subject_min_markers`), and how
    /// many fits taught it.
    subject_mm: [Vec3; MARKER_COUNT],
    subject_fits: [u16; MARKER_COUNT],
    /// Per [`LIMB_JOINTS`] entry: its filter (step 12).
    limbs: [LimbTrack; LIMB_JOINTS.len()],
    /// Per joint and per marker: its evidence cell after the last call (step 13).
    joint_cell: [u16; JOINT_COUNT],
    marker_cell: [u16; MARKER_COUNT],
    /// Step 0's filter of the model's places, markers then joints.
    model_track: [ModelTrack; KEYPOINT_COUNT],
    /// The rig's frame rate ([`Self::set_frame_rate_hz`]), Hz.
    frame_rate_hz: f32,
}

/// The fastest rig rate the refinement takes, Hz.
pub const MAX_FRAME_RATE_HZ: f32 = 1000.0;

/// One model keypoint's alpha-beta filter (step 0).
#[derive(Clone, Copy, Debug, Default)]
struct ModelTrack {
    place_mm: Vec3,
    /// Per frame set, mm.
    velocity_mm: Vec3,
    live: bool,
}

impl ModelTrack {
    /// The filtered place for the model's `place_mm` in this frame set (the filter's state
    /// moves on); a place not finite stops the filter and is returned as it is.
    fn update(&mut self, place_mm: Vec3, alpha: f32, beta: f32, reset_mm: f32) -> Vec3 {
        if !place_mm.is_finite() {
            self.live = false;
            return place_mm;
        }
        let predicted = self.place_mm + self.velocity_mm;
        let miss = place_mm - predicted;
        if !self.live || miss.length_squared() > reset_mm * reset_mm {
            // A first place, or a jump: started again there, at rest.
            self.velocity_mm = Vec3::ZERO;
            self.place_mm = place_mm;
            self.live = true;
            return place_mm;
        }
        self.place_mm = predicted + miss * alpha;
        self.velocity_mm += miss * beta;
        self.place_mm
    }
}

/// The joints the limb filter (step 12) smooths, each with the joint its limb hangs from
/// (the filter follows the limb's place relative to it): elbows, wrists, knees, ankles and
/// toes, from the shoulders and the hip joints.
pub const LIMB_JOINTS: [(usize, usize); 10] = [
    (joint::RIGHT_FORE_ARM, joint::RIGHT_ARM),
    (joint::RIGHT_HAND, joint::RIGHT_ARM),
    (joint::LEFT_FORE_ARM, joint::LEFT_ARM),
    (joint::LEFT_HAND, joint::LEFT_ARM),
    (joint::RIGHT_LEG, joint::RIGHT_UP_LEG),
    (joint::RIGHT_FOOT, joint::RIGHT_UP_LEG),
    (joint::RIGHT_TOE_BASE, joint::RIGHT_UP_LEG),
    (joint::LEFT_LEG, joint::LEFT_UP_LEG),
    (joint::LEFT_FOOT, joint::LEFT_UP_LEG),
    (joint::LEFT_TOE_BASE, joint::LEFT_UP_LEG),
];

/// Step 13's weight bins: the summed field weights (Gaussians of `field_scale_mm` on the
/// body's distances) of the labelled markers near a joint or a marker, at these edges.
pub const EVIDENCE_WEIGHT_EDGES: [f32; 6] = [0.05, 0.25, 0.5, 1.0, 1.5, 2.5];
/// Weight bins: one more than the edges.
pub const EVIDENCE_WEIGHT_BINS: usize = EVIDENCE_WEIGHT_EDGES.len() + 1;
/// Step 13's frame bins: the markers labelled in the whole frame set, at these edges (how
/// much of the body the cameras measured at all).
pub const EVIDENCE_LABELLED_EDGES: [u16; 3] = [10, 20, 30];
/// Labelled bins: one more than the edges.
pub const EVIDENCE_LABELLED_BINS: usize = EVIDENCE_LABELLED_EDGES.len() + 1;
/// Lost bins: no camera lost, one, two or more (`camera_lost_sets`; the near single-camera
/// points then reach further, and with two lost the body is half seen by one camera).
pub const EVIDENCE_LOST_BINS: usize = 3;
/// Frame bins: the labelled bin, once per lost bin.
pub const EVIDENCE_FRAME_BINS: usize = EVIDENCE_LOST_BINS * EVIDENCE_LABELLED_BINS;
/// A joint's evidence cells within a frame bin: the segment fits that placed it (none, one,
/// two or more) by weight bin.
const JOINT_CELLS_PER_FRAME_BIN: usize = 3 * EVIDENCE_WEIGHT_BINS;
/// A marker's within a frame bin: its [`Placement`] by weight bin.
const MARKER_CELLS_PER_FRAME_BIN: usize = 4 * EVIDENCE_WEIGHT_BINS;
/// A joint's evidence cells, `(frame bin * 3 + fits) * EVIDENCE_WEIGHT_BINS + weight bin`.
pub const JOINT_EVIDENCE_CELLS: usize = EVIDENCE_FRAME_BINS * JOINT_CELLS_PER_FRAME_BIN;
/// A marker's evidence cells,
/// `(frame bin * 4 + placement as usize) * EVIDENCE_WEIGHT_BINS + weight bin`.
pub const MARKER_EVIDENCE_CELLS: usize = EVIDENCE_FRAME_BINS * MARKER_CELLS_PER_FRAME_BIN;
/// The cells of a joint and a marker nothing measured.
const UNSEEN_JOINT_CELL: u16 = 0;
const UNSEEN_MARKER_CELL: u16 = (Placement::Guessed as usize * EVIDENCE_WEIGHT_BINS) as u16;
// Every cell index fits the `u16` a joint's or marker's cell is kept in.
const _: () = assert!(JOINT_EVIDENCE_CELLS <= u16::MAX as usize);
const _: () = assert!(MARKER_EVIDENCE_CELLS <= u16::MAX as usize);

/// How the last refinement placed a marker (step 13).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Placement {
    /// On the meeting point of two cameras' rays.
    TwoCameras = 0,
    /// On one camera's ray: a near single-camera point, or ray tracking.
    OneCamera = 1,
    /// Not measured; its segment's fit placed it.
    SegmentFit = 2,
    /// Not measured; the model and the field of the labelled markers' moves placed it.
    Guessed = 3,
}

impl Placement {
    /// The placement of a marker evidence cell.
    pub fn of_cell(cell: usize) -> Self {
        match (cell % MARKER_CELLS_PER_FRAME_BIN) / EVIDENCE_WEIGHT_BINS {
            0 => Self::TwoCameras,
            1 => Self::OneCamera,
            2 => Self::SegmentFit,
            _ => Self::Guessed,
        }
    }
}

/// The weight bin of a summed field weight ([`EVIDENCE_WEIGHT_EDGES`]).
pub fn evidence_weight_bin(weight: f32) -> usize {
    EVIDENCE_WEIGHT_EDGES
        .iter()
        .take_while(|e| weight >= **e)
        .count()
}

/// A new limb filter's velocity is unknown: this variance, (mm per frame set)^2.
const LIMB_VELOCITY_PRIOR_MM2: f32 = 1.0e4;

/// One limb joint's constant-velocity Kalman filter (the same on every axis).
#[derive(Clone, Copy, Debug, Default)]
struct LimbTrack {
    /// Its place relative to its anchor joint and its velocity per frame set, mm.
    offset_mm: Vec3,
    velocity_mm: Vec3,
    /// The covariances of place, place and velocity, and velocity, mm^2.
    p_xx: f32,
    p_xv: f32,
    p_vv: f32,
    live: bool,
}

/// A loaded subject calibration may move a marker at most this far from its place in the
/// training split's template, mm (suit jitter is about 10 mm; a marker put on another
/// segment or a file of another layout is farther).
pub const SUBJECT_MAX_OFFSET_MM: f32 = 60.0;

/// What the fits have taught about the subject (step 11), to show, save and load again
/// (a performer's calibration kept from a range-of-motion take, as a capture studio keeps
/// one per performer).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SubjectCalibration {
    /// Per marker: its place in its segment's template, mm (the training split's
    /// [`MARKER_TEMPLATE_MM`] until fits teach it; zero for a marker of a segment of fewer
    /// than three markers, which has no template).
    pub template_mm: [Vec3; MARKER_COUNT],
    /// Per marker: how many fits taught its place (0: the training split's).
    pub fits: [u16; MARKER_COUNT],
}

impl SubjectCalibration {
    /// The training split's templates, nothing taught.
    pub fn training() -> Self {
        Self {
            template_mm: MARKER_TEMPLATE_MM.map(Vec3::from),
            fits: [0; MARKER_COUNT],
        }
    }

    /// Whether marker `i`'s segment has a template (three markers or more).
    pub fn has_template(i: usize) -> bool {
        MARKER_SEGMENT
            .get(i)
            .is_some_and(|&s| segment_has_template(s as usize))
    }

    /// Markers whose place fits have taught.
    pub fn taught_markers(&self) -> usize {
        self.fits.iter().filter(|&&n| n > 0).count()
    }

    /// Segments (of those with a template) with at least one marker taught, and how many
    /// segments have a template.
    pub fn taught_segments(&self) -> (usize, usize) {
        let mut taught = 0;
        let mut with_template = 0;
        for segment in 0..JOINT_COUNT {
            if !segment_has_template(segment) {
                continue;
            }
            with_template += 1;
            if segment_members(segment).any(|i| self.fits[i] > 0) {
                taught += 1;
            }
        }
        (taught, with_template)
    }

    /// The farthest any marker sits from its place in the training split's template, mm.
    pub fn largest_offset_mm(&self) -> f32 {
        self.template_mm
            .iter()
            .zip(MARKER_TEMPLATE_MM)
            .map(|(t, m)| t.distance(Vec3::from(m)))
            .fold(0.0, f32::max)
    }

    /// Each segment's template put back onto the training split's place, turn and size by
    /// a similarity (what the calibration does after each fit teaches it, so the joints'
    /// places in the template, [`SEGMENT_JOINTS`], keep their meaning): what a loaded
    /// calibration is used as. A calibration so aligned stays as it is.
    pub fn aligned(&self) -> Self {
        let mut out = *self;
        for segment in 0..JOINT_COUNT {
            if !segment_has_template(segment) {
                continue;
            }
            let mut moved = out.template_mm;
            align_segment(&mut moved, segment);
            // A segment already in place keeps its exact values (a saved file loads as
            // it was saved).
            if segment_members(segment).any(|i| moved[i].distance(out.template_mm[i]) > 0.01) {
                for i in segment_members(segment) {
                    out.template_mm[i] = moved[i];
                }
            }
        }
        out
    }

    /// Checks a calibration before it is used: every place finite, none farther than
    /// [`SUBJECT_MAX_OFFSET_MM`] from the training split's, and none taught for a marker
    /// without a template.
    pub fn validate(&self) -> Result<(), SubjectError> {
        for (marker, (t, m)) in self.template_mm.iter().zip(MARKER_TEMPLATE_MM).enumerate() {
            if !t.is_finite() {
                return Err(SubjectError::NotFinite { marker });
            }
            if !Self::has_template(marker) {
                if *t != Vec3::from(m) || self.fits[marker] != 0 {
                    return Err(SubjectError::NoTemplate { marker });
                }
                continue;
            }
            let offset_mm = t.distance(Vec3::from(m));
            if offset_mm > SUBJECT_MAX_OFFSET_MM {
                return Err(SubjectError::TooFar { marker, offset_mm });
            }
        }
        Ok(())
    }
}

/// Whether `segment` has a template: three markers or more ([`MARKER_TEMPLATE_MM`]).
fn segment_has_template(segment: usize) -> bool {
    segment_members(segment).nth(2).is_some()
}

/// `segment`'s places in `template_mm` put onto the training split's template by a
/// similarity (the same place, turn and size).
fn align_segment(template_mm: &mut [Vec3; MARKER_COUNT], segment: usize) {
    let pairs =
        segment_members(segment).map(|i| (template_mm[i], Vec3::from(MARKER_TEMPLATE_MM[i])));
    if let Some(back) = segment::fit_similarity(pairs, true) {
        for i in segment_members(segment) {
            template_mm[i] = back.apply(template_mm[i]);
        }
    }
}

/// Why a subject calibration cannot be used (`marker`: its index in the 53-marker layout).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SubjectError {
    NotFinite { marker: usize },
    TooFar { marker: usize, offset_mm: f32 },
    NoTemplate { marker: usize },
}

impl core::fmt::Display for SubjectError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let name = |m: usize| crate::body::MARKER_LABELS.get(m).copied().unwrap_or("?");
        match *self {
            Self::NotFinite { marker } => {
                write!(
                    f,
                    "marker {} has a place that is not a number",
                    name(marker)
                )
            }
            Self::TooFar { marker, offset_mm } => write!(
                f,
                "marker {} sits {offset_mm:.1} mm from its place in the training template, \
                 more than {SUBJECT_MAX_OFFSET_MM} mm: not this marker layout",
                name(marker)
            ),
            Self::NoTemplate { marker } => write!(
                f,
                "marker {} is on a segment of fewer than three markers, which has no \
                 template to calibrate",
                name(marker)
            ),
        }
    }
}

/// The [`VISIBILITY`] column of a camera at `camera_world_mm` seen from a body at `hips`
/// facing `forward` (both horizontal): bin `k` holds the angles from the facing direction
/// to the camera (counter-clockwise seen from above) in `[-180 + 30 k, -180 + 30 (k + 1))`
/// degrees.
pub fn yaw_bin(forward: Vec3, hips_world_mm: Vec3, camera_world_mm: Vec3) -> Option<usize> {
    let to_camera = Vec3::new(
        camera_world_mm.x - hips_world_mm.x,
        0.0,
        camera_world_mm.z - hips_world_mm.z,
    );
    let f = Vec3::new(forward.x, 0.0, forward.z);
    if f.length_squared() < 1e-6 || to_camera.length_squared() < 1e-6 {
        return None;
    }
    let angle = libm::atan2f(f.z * to_camera.x - f.x * to_camera.z, f.dot(to_camera));
    let t = (angle + core::f32::consts::PI) / (2.0 * core::f32::consts::PI);
    Some(((t * YAW_BINS as f32) as usize).min(YAW_BINS - 1))
}

/// The body's horizontal facing direction from its joints: the hips' left-right axis turned
/// a quarter about +Y (zero for a degenerate pose).
pub fn body_forward(joints: &[Vec3; JOINT_COUNT]) -> Vec3 {
    let lateral = joints[joint::LEFT_UP_LEG] - joints[joint::RIGHT_UP_LEG];
    Vec3::new(-lateral.z, 0.0, lateral.x)
}

/// The closest approach of two rays `o + s u` (unit `u`): (s, t, distance between the two
/// closest points), or `None` for (nearly) parallel rays.
fn closest_approach(o1: Vec3, u1: Vec3, o2: Vec3, u2: Vec3) -> Option<(f32, f32, f32)> {
    let w0 = o1 - o2;
    let b = u1.dot(u2);
    let d = u1.dot(w0);
    let e = u2.dot(w0);
    let den = 1.0 - b * b;
    if den < 1e-6 {
        return None;
    }
    let s = (b * e - d) / den;
    let t = (e - b * d) / den;
    let gap = (o1 + u1 * s) - (o2 + u2 * t);
    Some((s, t, gap.length()))
}

/// The markers of `segment` (in [`MARKER_SEGMENT`]).
fn segment_members(segment: usize) -> impl Iterator<Item = usize> + Clone {
    (0..MARKER_COUNT).filter(move |&i| MARKER_SEGMENT[i] as usize == segment)
}

fn single_camera(mask: u8) -> Option<usize> {
    (mask.count_ones() == 1).then(|| mask.trailing_zeros() as usize)
}

/// Per camera id, the centre (world mm) of each of `cameras` (ids of 8 and above are left
/// out): where its points' rays start.
pub fn camera_centres<'a>(
    cameras: impl IntoIterator<Item = &'a crate::frame::CameraModel>,
) -> [Option<Vec3>; MAX_CAMERAS] {
    let mut centres = [None; MAX_CAMERAS];
    for camera in cameras {
        if let Some(c) = centres.get_mut(camera.id() as usize) {
            *c = Some(camera.position_world_mm());
        }
    }
    centres
}

/// The ray of a single-camera cloud point: (camera id, the camera's centre, the unit
/// direction, the measured distance along it, mm); `None` for a point several cameras
/// merged, of a camera without a centre, or at the centre itself.
fn ray_of(
    point: &CloudPoint,
    camera_centres_world_mm: &[Option<Vec3>; MAX_CAMERAS],
) -> Option<(usize, Vec3, Vec3, f32)> {
    let c = single_camera(point.camera_mask)?;
    let o = (*camera_centres_world_mm.get(c)?)?;
    let v = point.position_world_mm - o;
    let len = v.length();
    (len > 1.0).then(|| (c, o, v / len, len))
}

/// A marker measured on one camera's ray: the ray, the distance along it where it was
/// measured, and that distance's error (standard deviation).
#[derive(Clone, Copy, Debug, PartialEq)]
struct MeasuredRay {
    origin: Vec3,
    direction: Vec3,
    distance_mm: f32,
    sigma_mm: f32,
}

impl MeasuredRay {
    /// The point of the ray for a place `sigma_mm` off along it: across the ray where the ray
    /// is, along it the place's distance and the measured one, weighed by their errors.
    fn towards(&self, place: Vec3, sigma_mm: f32) -> Vec3 {
        let prior_w = 1.0 / (sigma_mm * sigma_mm);
        let measured_w = 1.0 / (self.sigma_mm * self.sigma_mm);
        let along = (place - self.origin).dot(self.direction);
        self.origin
            + self.direction
                * ((along * prior_w + self.distance_mm * measured_w) / (prior_w + measured_w))
    }
}

/// Greedy assignment: sorts `pairings` cheapest first and keeps only those whose marker and
/// point are both still free (marking them taken), in that order.
fn cheapest_first<const N: usize>(
    pairings: &mut HVec<Pairing, N>,
    marker_taken: &mut [bool; MARKER_COUNT],
    point_taken: &mut [bool],
) {
    pairings.sort_unstable_by(|x, y| x.cost_mm.total_cmp(&y.cost_mm));
    pairings.retain(|p| {
        let (i, k) = (p.marker as usize, p.point as usize);
        if marker_taken[i] || point_taken[k] {
            return false;
        }
        marker_taken[i] = true;
        point_taken[k] = true;
        true
    });
}

impl Refiner {
    pub fn new(config: RefineConfig) -> Self {
        Self {
            config,
            candidates: HVec::new(),
            used: [false; crate::fuse::MAX_CLOUD_POINTS],
            triangulated: HVec::new(),
            pairings: HVec::new(),
            predicted: [Vec3::ZERO; MARKER_COUNT],
            label: [None; MARKER_COUNT],
            yaw_bin: [None; MAX_CAMERAS],
            fixed: [false; MARKER_COUNT],
            ray_mask: [0; MARKER_COUNT],
            rays: HVec::new(),
            last_fit: [None; JOINT_COUNT],
            last: [Vec3::ZERO; MARKER_COUNT],
            last_measured: [false; MARKER_COUNT],
            before: [Vec3::ZERO; MARKER_COUNT],
            before_measured: [false; MARKER_COUNT],
            first_single: 0,
            single_cloud: [0; MAX_TRIANGULATED],
            singles_released: false,
            camera_silent_sets: [0; MAX_CAMERAS],
            rig_cameras: 0,
            cameras_lost: 0,
            subject_mm: MARKER_TEMPLATE_MM.map(Vec3::from),
            subject_fits: [0; MARKER_COUNT],
            limbs: [LimbTrack::default(); LIMB_JOINTS.len()],
            joint_cell: [UNSEEN_JOINT_CELL; JOINT_COUNT],
            marker_cell: [UNSEEN_MARKER_CELL; MARKER_COUNT],
            model_track: [ModelTrack::default(); KEYPOINT_COUNT],
            frame_rate_hz: REFERENCE_RATE_HZ,
        }
    }

    /// Tells the refinement the rig's frame rate (the default is [`REFERENCE_RATE_HZ`]):
    /// the settings counted in frame sets are then the same in seconds
    /// ([`RefineConfig::at_rate`]). A rate not positive, not finite or over
    /// [`MAX_FRAME_RATE_HZ`] is refused and changes nothing.
    pub fn set_frame_rate_hz(&mut self, frame_rate_hz: f32) -> Result<(), RefineConfigError> {
        if !(frame_rate_hz.is_finite() && frame_rate_hz > 0.0 && frame_rate_hz <= MAX_FRAME_RATE_HZ)
        {
            return Err(RefineConfigError::FrameRate(frame_rate_hz));
        }
        self.frame_rate_hz = frame_rate_hz;
        Ok(())
    }

    /// The rig's frame rate the refinement counts frame sets at, Hz.
    pub fn frame_rate_hz(&self) -> f32 {
        self.frame_rate_hz
    }

    /// The settings counted in frame sets at the rig's rate.
    pub fn rated(&self) -> RatedSettings {
        self.config.at_rate(self.frame_rate_hz)
    }

    /// Forgets what the fits taught about the subject (a new subject): the segment
    /// templates are the training split's again.
    pub fn forget_subject(&mut self) {
        self.subject_mm = MARKER_TEMPLATE_MM.map(Vec3::from);
        self.subject_fits = [0; MARKER_COUNT];
    }

    /// Marker `i`'s place in its segment's template for the subject so far (mm).
    pub fn subject_template_mm(&self, i: usize) -> Option<Vec3> {
        self.subject_mm.get(i).copied()
    }

    /// What the fits have taught about the subject so far.
    pub fn subject(&self) -> SubjectCalibration {
        SubjectCalibration {
            template_mm: self.subject_mm,
            fits: self.subject_fits,
        }
    }

    /// Starts from a saved subject calibration (checked first; nothing changes when it is
    /// refused), [aligned](SubjectCalibration::aligned). Its fit counts above
    /// `subject_max_fits` count as that many.
    pub fn set_subject(&mut self, subject: &SubjectCalibration) -> Result<(), SubjectError> {
        subject.validate()?;
        self.subject_mm = subject.aligned().template_mm;
        let most = self.config.subject_max_fits;
        self.subject_fits = subject.fits.map(|n| n.min(most));
        Ok(())
    }

    /// Subject calibration (`subject_min_markers`): each segment fitted in this frame set
    /// with enough markers labelled on two cameras' points, each within
    /// `segment_residual_mm` of its fitted place, moves those markers' template places
    /// towards their places in the fit; the segment's template is then put back onto the
    /// training split's by a similarity (so its joints' places, [`SEGMENT_JOINTS`], keep
    /// their meaning).
    fn calibrate_subject(&mut self, fits: &[Option<Similarity>; JOINT_COUNT]) -> u16 {
        let c = self.config;
        let mut taught_segments = 0;
        if c.subject_min_markers == 0 {
            return 0;
        }
        for (segment, fit) in fits.iter().enumerate() {
            let Some(fit) = fit else {
                continue;
            };
            let size = segment_members(segment).count();
            let need = usize::from(c.subject_min_markers).min(size).max(3);
            let inverse = fit.rotation.inverse();
            let mut taught: HVec<(usize, Vec3), { segment::MAX_MEMBERS }> = HVec::new();
            for i in segment_members(segment) {
                let Some(k) = self.label[i] else {
                    continue;
                };
                if usize::from(k) >= self.first_single {
                    continue;
                }
                let at = self.triangulated[usize::from(k)].position_world_mm;
                if fit.apply(self.subject_mm[i]).distance(at) > c.segment_residual_mm {
                    continue;
                }
                let local = inverse * (at - fit.translation) / fit.scale.max(1e-6);
                if taught.push((i, local)).is_err() {
                    break;
                }
            }
            if taught.len() < need {
                continue;
            }
            taught_segments += 1;
            for (i, local) in &taught {
                let n = self.subject_fits[*i];
                let w = 1.0 / (f32::from(n) + 1.0 + c.subject_prior_fits);
                self.subject_mm[*i] += (*local - self.subject_mm[*i]) * w;
                self.subject_fits[*i] = n.saturating_add(1).min(c.subject_max_fits);
            }
            // Back onto the training split's template: the same place, turn and size.
            align_segment(&mut self.subject_mm, segment);
        }
        taught_segments
    }

    /// Forgets the tracks (the next frame set does not follow the last one).
    pub fn forget(&mut self) {
        self.last_measured = [false; MARKER_COUNT];
        self.before_measured = [false; MARKER_COUNT];
        self.last_fit = [None; JOINT_COUNT];
        self.limbs = [LimbTrack::default(); LIMB_JOINTS.len()];
        self.model_track = [ModelTrack::default(); KEYPOINT_COUNT];
    }

    /// The cameras that measured marker `i` in the last call: the two whose rays met at it,
    /// the one whose near point it took (`single_camera_sigma_max_mm`), or the one whose
    /// ray tracking placed it on; `None` for a marker the model and the field placed.
    pub fn measured_by(&self, marker: usize) -> Option<u8> {
        if let Some(t) = self.label_of(marker) {
            return Some(t.camera_mask);
        }
        self.ray_mask.get(marker).copied().filter(|m| *m != 0)
    }

    /// Joint `j`'s evidence cell after the last call (step 13; [`JOINT_EVIDENCE_CELLS`]).
    pub fn joint_evidence(&self, j: usize) -> usize {
        self.joint_cell
            .get(j)
            .map_or(UNSEEN_JOINT_CELL, |c| *c)
            .into()
    }

    /// Marker `i`'s evidence cell after the last call (step 13; [`MARKER_EVIDENCE_CELLS`]).
    pub fn marker_evidence(&self, i: usize) -> usize {
        self.marker_cell
            .get(i)
            .map_or(UNSEEN_MARKER_CELL, |c| *c)
            .into()
    }

    /// How likely joint `j` is within 50 mm of where the last call put it, 0..1: the rate
    /// counted on the training split for its evidence cell ([`JOINT_CONFIDENCE`]).
    pub fn joint_confidence(&self, j: usize) -> f32 {
        JOINT_CONFIDENCE
            .get(j)
            .and_then(|row| row.get(self.joint_evidence(j)))
            .map_or(0.0, |c| f32::from(*c) / 255.0)
    }

    /// How likely marker `i` is within 50 mm of where the last call put it, 0..1
    /// ([`MARKER_CONFIDENCE`]).
    pub fn marker_confidence(&self, i: usize) -> f32 {
        MARKER_CONFIDENCE
            .get(i)
            .and_then(|row| row.get(self.marker_evidence(i)))
            .map_or(0.0, |c| f32::from(*c) / 255.0)
    }

    /// Step 13: each joint's and marker's evidence cell, from what placed it and how much
    /// the labelled markers near it weigh.
    fn judge(&mut self, fitted: &[Option<Similarity>; JOINT_COUNT]) {
        let labelled = self.labelled_count();
        let frame_bin = EVIDENCE_LABELLED_EDGES
            .iter()
            .take_while(|e| labelled >= **e)
            .count()
            + usize::from(self.cameras_lost).min(EVIDENCE_LOST_BINS - 1) * EVIDENCE_LABELLED_BINS;
        for (j, distances) in JOINT_MARKER_MM.iter().enumerate() {
            let fits = self.placing_fits(j, fitted).count().min(2);
            let weight: f32 = self.labelled_weights(distances).map(|(_, _, w)| w).sum();
            self.joint_cell[j] = (frame_bin * JOINT_CELLS_PER_FRAME_BIN
                + fits * EVIDENCE_WEIGHT_BINS
                + evidence_weight_bin(weight)) as u16;
        }
        for i in 0..MARKER_COUNT {
            let placement = match self.label[i] {
                Some(t) if usize::from(t) < self.first_single => Placement::TwoCameras,
                Some(_) => Placement::OneCamera,
                None if self.ray_mask[i] != 0 => Placement::OneCamera,
                None if fitted
                    .get(usize::from(MARKER_SEGMENT[i]))
                    .is_some_and(|f| f.is_some()) =>
                {
                    Placement::SegmentFit
                }
                None => Placement::Guessed,
            };
            let weight: f32 = self
                .labelled_weights(&MARKER_MARKER_MM[i])
                .filter(|(k, _, _)| *k != i)
                .map(|(_, _, w)| w)
                .sum();
            self.marker_cell[i] = (frame_bin * MARKER_CELLS_PER_FRAME_BIN
                + placement as usize * EVIDENCE_WEIGHT_BINS
                + evidence_weight_bin(weight)) as u16;
        }
    }

    /// Where tracking expects marker `i` (it was measured in the last frame set), moving on
    /// at its last velocity when it was measured in the one before too.
    fn expected(&self, i: usize) -> Option<Vec3> {
        if !self.last_measured[i] {
            return None;
        }
        let p = self.last[i];
        Some(if self.before_measured[i] {
            p + (p - self.before[i])
        } else {
            p
        })
    }

    /// The triangulated markers of the last [`Self::refine`] call, then the near
    /// single-camera points that joined them (one bit in their masks).
    pub fn triangulated(&self) -> &[Triangulated] {
        &self.triangulated
    }

    /// The triangulated point marker `i` was labelled with in the last call, if any.
    pub fn label_of(&self, marker: usize) -> Option<&Triangulated> {
        self.label
            .get(marker)
            .copied()
            .flatten()
            .and_then(|k| self.triangulated.get(k as usize))
    }

    fn depth_sigma_mm(&self, distance_mm: f32) -> f32 {
        let m = distance_mm / 1000.0;
        self.config.depth_sigma_at_1m_mm * m * m + self.config.depth_sigma_floor_mm
    }

    /// Counts, per camera of the rig (every camera that has had a centre so far), the frame
    /// sets in a row in which it gave no point of its own (seen by it alone) in `cloud`,
    /// with or without a centre in them; a camera silent for `camera_lost_sets` sets is lost
    /// ([`Self::cameras_lost`]) until it gives a point again.
    fn count_silent_cameras(
        &mut self,
        cloud: &[CloudPoint],
        camera_centres_world_mm: &[Option<Vec3>; MAX_CAMERAS],
        need: u16,
    ) {
        // A camera's own points: most of a live camera's are (its rays); a point fused from
        // several cameras' does not show that each of them still gives points.
        let seen = cloud
            .iter()
            .filter(|p| p.camera_mask.count_ones() == 1)
            .fold(0u8, |m, p| m | p.camera_mask);
        for (c, centre) in camera_centres_world_mm.iter().enumerate() {
            if centre.is_some() {
                self.rig_cameras |= 1 << c;
            }
        }
        let mut lost = 0;
        for (c, silent) in self.camera_silent_sets.iter_mut().enumerate() {
            if self.rig_cameras & (1 << c) == 0 || seen & (1 << c) != 0 {
                *silent = 0;
                continue;
            }
            *silent = silent.saturating_add(1);
            lost += u8::from(need > 0 && *silent >= need);
        }
        self.cameras_lost = lost;
    }

    /// Whether the last refinement found a camera of the rig lost (`camera_lost_sets`).
    pub fn camera_lost(&self) -> bool {
        self.cameras_lost > 0
    }

    /// How many cameras of the rig the last refinement found lost (`camera_lost_sets`).
    pub fn cameras_lost(&self) -> u8 {
        self.cameras_lost
    }

    /// Makes the cameras `cameras` (bit c: camera id c) the rig's from now on, though they
    /// have had no centre yet: one that is in the calibration but missing from the start is
    /// counted silent from the first frame set, and lost after `camera_lost_sets`.
    pub fn add_rig_cameras(&mut self, cameras: u8) {
        self.rig_cameras |= cameras;
    }

    /// Step 1: the meeting points of pairs of rays (`camera_centres_world_mm[c]` is camera
    /// `c`'s centre; points of cameras without one take no part).
    pub fn triangulate(
        &mut self,
        cloud: &[CloudPoint],
        camera_centres_world_mm: &[Option<Vec3>; MAX_CAMERAS],
    ) -> RefineStats {
        let mut stats = RefineStats::default();
        self.candidates.clear();
        self.triangulated.clear();
        let n = cloud.len().min(self.used.len());
        stats.overflowed += (cloud.len() - n) as u32;
        let ray = |p: &CloudPoint| ray_of(p, camera_centres_world_mm);
        let gate = self.config.depth_gate_sigmas;
        for a in 0..n {
            let Some((ca, oa, ua, la)) = ray(&cloud[a]) else {
                continue;
            };
            for (b, pb) in cloud.iter().enumerate().take(n).skip(a + 1) {
                let Some((cb, ob, ub, lb)) = ray(pb) else {
                    continue;
                };
                if ca == cb {
                    continue;
                }
                let Some((s, t, gap)) = closest_approach(oa, ua, ob, ub) else {
                    continue;
                };
                if gap >= self.config.ray_gate_mm
                    || (s - la).abs() >= gate * self.depth_sigma_mm(la)
                    || (t - lb).abs() >= gate * self.depth_sigma_mm(lb)
                {
                    continue;
                }
                if self
                    .candidates
                    .push(Candidate {
                        ray_distance_mm: gap,
                        a: a as u16,
                        b: b as u16,
                    })
                    .is_err()
                {
                    stats.overflowed += 1;
                }
            }
        }
        self.candidates
            .sort_unstable_by(|x, y| x.ray_distance_mm.total_cmp(&y.ray_distance_mm));
        self.used[..n].fill(false);
        for c in &self.candidates {
            let (a, b) = (c.a as usize, c.b as usize);
            if self.used[a] || self.used[b] {
                continue;
            }
            let (Some((_, oa, ua, _)), Some((_, ob, ub, _))) = (ray(&cloud[a]), ray(&cloud[b]))
            else {
                continue;
            };
            let Some((s, t, _)) = closest_approach(oa, ua, ob, ub) else {
                continue;
            };
            let point = Triangulated {
                position_world_mm: ((oa + ua * s) + (ob + ub * t)) * 0.5,
                camera_mask: cloud[a].camera_mask | cloud[b].camera_mask,
            };
            if self.triangulated.push(point).is_err() {
                stats.overflowed += 1;
                continue;
            }
            self.used[a] = true;
            self.used[b] = true;
        }
        self.first_single = self.triangulated.len();
        self.singles_released = false;
        let cap_mm = if self.camera_lost() {
            self.config.single_camera_sigma_max_lost_mm
        } else {
            self.config.single_camera_sigma_max_mm
        };
        if cap_mm > 0.0 {
            for (k, p) in cloud[..n].iter().enumerate() {
                if self.used[k] {
                    continue;
                }
                let Some((_, _, _, measured)) = ray(p) else {
                    continue;
                };
                if self.depth_sigma_mm(measured) > cap_mm {
                    continue;
                }
                let index = self.triangulated.len();
                let point = Triangulated {
                    position_world_mm: p.position_world_mm,
                    camera_mask: p.camera_mask,
                };
                if self.triangulated.push(point).is_err() {
                    stats.overflowed += 1;
                    continue;
                }
                self.single_cloud[index] = k as u16;
                self.used[k] = true;
            }
        }
        stats.triangulated = self.first_single as u16;
        stats.single_camera = (self.triangulated.len() - self.first_single) as u16;
        stats
    }

    /// Steps 1-5: refines the model's `markers` and `joints` (world mm) in place with the
    /// cloud's rays. `follows_previous`: this frame set comes right after the one of the
    /// last call (tracking carries labels over; `false` forgets the tracks). Without a
    /// measured marker nothing moves.
    pub fn refine(
        &mut self,
        cloud: &[CloudPoint],
        camera_centres_world_mm: &[Option<Vec3>; MAX_CAMERAS],
        markers: &mut [Vec3; MARKER_COUNT],
        joints: &mut [Vec3; JOINT_COUNT],
        follows_previous: bool,
    ) -> RefineStats {
        if !follows_previous {
            self.forget();
        }
        let rated = self.rated();
        self.count_silent_cameras(cloud, camera_centres_world_mm, rated.camera_lost_sets);
        let mut stats = self.triangulate(cloud, camera_centres_world_mm);
        stats.cameras_lost = self.cameras_lost;
        self.label = [None; MARKER_COUNT];
        self.fixed = [false; MARKER_COUNT];
        self.ray_mask = [0; MARKER_COUNT];
        self.joint_cell = [UNSEEN_JOINT_CELL; JOINT_COUNT];
        self.marker_cell = [UNSEEN_MARKER_CELL; MARKER_COUNT];
        if markers.iter().any(|m| !m.is_finite()) {
            self.forget();
            return stats;
        }
        if rated.model_filter_alpha < 1.0 {
            let (alpha, beta) = (rated.model_filter_alpha, rated.model_filter_beta);
            let reset_mm = self.config.model_filter_reset_mm;
            let tracks = self.model_track.iter_mut();
            for (p, t) in markers.iter_mut().chain(joints.iter_mut()).zip(tracks) {
                *p = t.update(*p, alpha, beta, reset_mm);
            }
        }
        self.predicted = *markers;
        self.yaw_bin = [None; MAX_CAMERAS];
        if joints.iter().all(|j| j.is_finite()) {
            let forward = body_forward(joints);
            for (bin, centre) in self.yaw_bin.iter_mut().zip(camera_centres_world_mm) {
                *bin = centre
                    .and_then(|c| yaw_bin(forward, joints[joint::HIPS], c))
                    .map(|b| b as u8);
            }
        }
        stats.tracked = self.track_round();
        let mut labelled = stats.tracked;
        if labelled > 0 {
            self.place(markers);
        }
        for _ in 0..self.config.rounds {
            if self.triangulated.is_empty() {
                break;
            }
            let previous = self.label;
            let now = self.label_round(markers, self.config.label_gate_mm);
            if now == 0 {
                // Keep the last round that labelled something (its markers are in place).
                self.label = previous;
                break;
            }
            labelled = now;
            self.place(markers);
        }
        if self.config.segment_match_min > 0 && !self.triangulated.is_empty() {
            stats.segments_matched = self.match_segments(markers, cloud, camera_centres_world_mm);
            labelled = self.labelled_count();
            if labelled > 0 {
                self.place(markers);
            }
        }
        self.release_singles();
        if self.config.segment_rays {
            stats.ray_tracked =
                self.track_rays(cloud, camera_centres_world_mm, markers, &mut stats);
        }
        // This set's segment fits, kept for the next set (`segment_hold`).
        let mut fitted = [None; JOINT_COUNT];
        if labelled > 0 {
            for (j, distances) in joints.iter_mut().zip(JOINT_MARKER_MM.iter()) {
                if j.is_finite() {
                    *j += self.field(distances, self.config.joint_field_shrink);
                }
            }
            if self.config.segment_min_markers > 0 {
                // Where the model and the field put the joints, for every pass's fits to be
                // weighed with (`joint_model_sigma_mm`).
                let before_fits = *joints;
                fitted = self.fit_segments(
                    cloud,
                    camera_centres_world_mm,
                    markers,
                    joints,
                    &before_fits,
                    &mut stats,
                );
                labelled = self.labelled_count();
                // Further passes: the labels so far kept, the markers left unlabelled paired
                // with the points left (within `segment_pass_gate_mm` of their places now),
                // and the segments fitted again.
                for _pass in 1..self.config.segment_passes {
                    for i in 0..MARKER_COUNT {
                        self.fixed[i] |= self.label[i].is_some();
                    }
                    let now = self.label_round(markers, self.config.segment_pass_gate_mm);
                    if now <= labelled {
                        break;
                    }
                    for (m, l) in markers.iter_mut().zip(self.label) {
                        if let Some(k) = l {
                            *m = self.triangulated[k as usize].position_world_mm;
                        }
                    }
                    fitted = self.fit_segments(
                        cloud,
                        camera_centres_world_mm,
                        markers,
                        joints,
                        &before_fits,
                        &mut stats,
                    );
                    labelled = self.labelled_count();
                }
            }
        }
        stats.labelled = labelled;
        stats.labelled_single_camera = self
            .label
            .iter()
            .flatten()
            .filter(|k| **k as usize >= self.first_single)
            .count() as u16;
        if !self.config.segment_rays {
            stats.ray_tracked =
                self.track_rays(cloud, camera_centres_world_mm, markers, &mut stats);
        }
        stats.subject_taught = self.calibrate_subject(&fitted);
        if labelled > 0 {
            self.filter_limbs(joints, &fitted, &rated);
        } else {
            self.limbs = [LimbTrack::default(); LIMB_JOINTS.len()];
        }
        self.judge(&fitted);
        self.last_fit = fitted;
        self.before = self.last;
        self.before_measured = self.last_measured;
        self.last = *markers;
        for i in 0..MARKER_COUNT {
            self.last_measured[i] = self.label[i].is_some() || self.ray_mask[i] != 0;
        }
        stats
    }

    /// Step 12: each limb joint's place relative to the joint its limb hangs from
    /// ([`LIMB_JOINTS`]) is filtered over the frame sets (constant velocity, process noise
    /// `limb_filter_process_mm`), each frame set's place weighed by how far off it may be
    /// ([`Self::limb_sigma_mm`]); a place beyond `limb_filter_maneuver_gate` standard
    /// deviations of the prediction is a move, taken at once. The first frame set of a
    /// track takes its places. `rated`: the settings at the rig's rate ([`Self::rated`],
    /// worked out once per frame set by [`Self::refine`]).
    fn filter_limbs(
        &mut self,
        joints: &mut [Vec3; JOINT_COUNT],
        fitted: &[Option<Similarity>; JOINT_COUNT],
        rated: &RatedSettings,
    ) {
        let cfg = self.config;
        if rated.limb_filter_process_mm <= 0.0 {
            return;
        }
        let q2 = rated.limb_filter_process_mm * rated.limb_filter_process_mm;
        let sigmas: [f32; LIMB_JOINTS.len()] =
            core::array::from_fn(|n| self.limb_sigma_mm(LIMB_JOINTS[n].0, fitted));
        for ((track, &(j, anchor)), sigma) in
            self.limbs.iter_mut().zip(LIMB_JOINTS.iter()).zip(sigmas)
        {
            let (at, from) = (joints[j], joints[anchor]);
            if !(at.is_finite() && from.is_finite()) {
                track.live = false;
                continue;
            }
            let z = at - from;
            let r = sigma * sigma;
            if !track.live {
                *track = LimbTrack {
                    offset_mm: z,
                    velocity_mm: Vec3::ZERO,
                    p_xx: r,
                    p_xv: 0.0,
                    p_vv: rated.limb_velocity_prior_mm2,
                    live: true,
                };
                continue;
            }
            // Predict one frame set on, then weigh in this one's place.
            let x = track.offset_mm + track.velocity_mm;
            let mut p_xx = track.p_xx + 2.0 * track.p_xv + track.p_vv + q2 / 4.0;
            let p_xv = track.p_xv + track.p_vv + q2 / 2.0;
            let p_vv = track.p_vv + q2;
            let innovation = z - x;
            // A move the constant velocity does not explain: take it at once.
            let gate = cfg.limb_filter_maneuver_gate;
            let per_axis = innovation.length_squared() / 3.0;
            if gate > 0.0 && per_axis > gate * gate * (p_xx + r) {
                p_xx += per_axis - gate * gate * (p_xx + r);
            }
            let k_x = p_xx / (p_xx + r);
            let k_v = p_xv / (p_xx + r);
            track.offset_mm = x + innovation * k_x;
            track.velocity_mm += innovation * k_v;
            track.p_vv = p_vv - k_v * p_xv;
            track.p_xv = p_xv * (1.0 - k_x);
            track.p_xx = p_xx * (1.0 - k_x);
            joints[j] = from + track.offset_mm;
        }
    }

    /// How far off limb joint `j`'s place in this frame set may be (step 12), standard
    /// deviation, mm: a fit's (`limb_filter_fitted_sigma_mm` with the joint's spread on
    /// the segment), else the model's and the field's (`limb_filter_unfitted_sigma_mm`,
    /// less where labelled markers are near it on the body: `limb_filter_marker_weight`).
    fn limb_sigma_mm(&self, j: usize, fitted: &[Option<Similarity>; JOINT_COUNT]) -> f32 {
        let cfg = &self.config;
        let mut sigma = cfg.limb_filter_unfitted_sigma_mm;
        if cfg.limb_filter_marker_weight > 0.0 {
            let weight: f32 = self
                .labelled_weights(&JOINT_MARKER_MM[j])
                .map(|(_, _, w)| w)
                .sum();
            sigma /= sqrt(1.0 + weight * cfg.limb_filter_marker_weight);
        }
        for sj in self.placing_fits(j, fitted) {
            let fit = sqrt(
                cfg.limb_filter_fitted_sigma_mm * cfg.limb_filter_fitted_sigma_mm
                    + sj.spread_mm * sj.spread_mm,
            );
            sigma = sigma.min(fit);
        }
        sigma
    }

    /// The entries of [`SEGMENT_JOINTS`] through which this frame set's fits placed joint
    /// `j`: its segments that were fitted and hold it within `segment_joint_spread_mm`.
    fn placing_fits<'a>(
        &self,
        j: usize,
        fitted: &'a [Option<Similarity>; JOINT_COUNT],
    ) -> impl Iterator<Item = &'static SegmentJoint> + 'a {
        let spread = self.config.segment_joint_spread_mm;
        SEGMENT_JOINTS.iter().filter(move |sj| {
            sj.joint as usize == j
                && sj.spread_mm <= spread
                && fitted.get(sj.segment as usize).is_some_and(|f| f.is_some())
        })
    }

    /// Labelled markers at their triangulated points, the others carried by the field.
    fn place(&self, markers: &mut [Vec3; MARKER_COUNT]) {
        for (i, m) in markers.iter_mut().enumerate() {
            *m = match self.label[i] {
                Some(k) => self.triangulated[k as usize].position_world_mm,
                None => {
                    self.predicted[i] + self.field(&MARKER_MARKER_MM[i], self.config.field_shrink)
                }
            };
        }
    }

    /// Step 5, first half: the tracked markers keep their labels on the triangulated points
    /// nearest where they are expected, closest first.
    fn track_round(&mut self) -> u16 {
        self.pairings.clear();
        let gate2 = self.config.track_gate_mm * self.config.track_gate_mm;
        for i in 0..MARKER_COUNT {
            let Some(e) = self.expected(i) else { continue };
            for (k, t) in self.triangulated.iter().enumerate() {
                let d2 = e.distance_squared(t.position_world_mm);
                if d2 < gate2 {
                    // Capacity MARKER_COUNT * MAX_TRIANGULATED: cannot fail.
                    let _ = self.pairings.push(Pairing {
                        cost_mm: sqrt(d2),
                        marker: i as u8,
                        point: k as u8,
                    });
                }
            }
        }
        let mut marker_taken = self.label.map(|l| l.is_some());
        cheapest_first(
            &mut self.pairings,
            &mut marker_taken,
            &mut [false; MAX_TRIANGULATED],
        );
        for p in &self.pairings {
            self.label[p.marker as usize] = Some(p.point);
            self.fixed[p.marker as usize] = true;
        }
        self.pairings.len() as u16
    }

    /// Step 5, second half: tracked markers that no two cameras measured now, placed on the
    /// single-camera rays passing nearest where they are expected, closest first.
    fn track_rays(
        &mut self,
        cloud: &[CloudPoint],
        camera_centres_world_mm: &[Option<Vec3>; MAX_CAMERAS],
        markers: &mut [Vec3; MARKER_COUNT],
        stats: &mut RefineStats,
    ) -> u16 {
        self.pairings.clear();
        let n = cloud.len().min(self.used.len());
        for i in 0..MARKER_COUNT {
            if self.label[i].is_some() {
                continue;
            }
            let Some(e) = self.expected(i) else { continue };
            stats.overflowed += self.push_ray_pairings(
                i,
                e,
                self.config.ray_track_gate_mm,
                &cloud[..n],
                camera_centres_world_mm,
            );
        }
        cheapest_first(
            &mut self.pairings,
            &mut [false; MARKER_COUNT],
            &mut [false; crate::fuse::MAX_CLOUD_POINTS],
        );
        for p in &self.pairings {
            let (i, point) = (p.marker as usize, cloud[p.point as usize]);
            // Both were there when the pairing was made.
            let (Some(e), Some(ray)) = (self.expected(i), ray_of(&point, camera_centres_world_mm))
            else {
                continue;
            };
            markers[i] = self.on_ray(ray, e, self.config.track_sigma_mm);
            self.ray_mask[i] = point.camera_mask;
        }
        self.ray_mask.iter().filter(|m| **m != 0).count() as u16
    }

    /// Pairs marker `i` with each unused single-camera point of `cloud` whose ray passes in
    /// front of its camera within `gate_mm` of `place`, its cost the distance off the ray;
    /// returns how many were left out for room.
    fn push_ray_pairings(
        &mut self,
        i: usize,
        place: Vec3,
        gate_mm: f32,
        cloud: &[CloudPoint],
        camera_centres_world_mm: &[Option<Vec3>; MAX_CAMERAS],
    ) -> u32 {
        let mut left_out = 0;
        for (k, p) in cloud.iter().enumerate() {
            if self.used[k] {
                continue;
            }
            let Some((_, o, u, _)) = ray_of(p, camera_centres_world_mm) else {
                continue;
            };
            let rel = place - o;
            let along = rel.dot(u);
            let off_ray = (rel - u * along).length();
            if along > 0.0
                && off_ray < gate_mm
                && self
                    .pairings
                    .push(Pairing {
                        cost_mm: off_ray,
                        marker: i as u8,
                        point: k as u8,
                    })
                    .is_err()
            {
                left_out += 1;
            }
        }
        left_out
    }

    /// The point of a single-camera `ray` (from [`ray_of`]) for a marker expected at
    /// `place`: across the ray where the ray is, along it the measured distance and the
    /// place's, weighed by the depth error and `sigma_mm`.
    fn on_ray(&self, ray: (usize, Vec3, Vec3, f32), place: Vec3, sigma_mm: f32) -> Vec3 {
        let (_, origin, direction, distance_mm) = ray;
        MeasuredRay {
            origin,
            direction,
            distance_mm,
            sigma_mm: self.depth_sigma_mm(distance_mm),
        }
        .towards(place, sigma_mm)
    }

    /// The ray marker `i` was measured on, for the fits' rounds: the ray of its near
    /// single-camera point, at its measured distance with the depth error there, or
    /// (`segment_rays`) the ray ray tracking put it on, at the distance it put it at, whose
    /// error is that of tracking's weighing (`track_sigma_mm` against the depth error);
    /// `None` for a triangulated or unmeasured marker.
    fn measured_ray(
        &self,
        i: usize,
        markers: &[Vec3; MARKER_COUNT],
        camera_centres_world_mm: &[Option<Vec3>; MAX_CAMERAS],
    ) -> Option<MeasuredRay> {
        let (position_world_mm, camera_mask, tracked) = match self.label[i] {
            Some(k) if k as usize >= self.first_single => {
                let t = self.triangulated[k as usize];
                (t.position_world_mm, t.camera_mask, false)
            }
            Some(_) => return None,
            None if self.config.segment_rays && self.ray_mask[i] != 0 => {
                (markers[i], self.ray_mask[i], true)
            }
            None => return None,
        };
        let point = CloudPoint {
            position_world_mm,
            camera_mask,
            observation_count: 1,
        };
        let (_, origin, direction, distance_mm) = ray_of(&point, camera_centres_world_mm)?;
        let depth = self.depth_sigma_mm(distance_mm);
        let track = self.config.track_sigma_mm;
        let sigma_mm = if tracked {
            1.0 / sqrt(1.0 / (track * track) + 1.0 / (depth * depth))
        } else {
            depth
        };
        Some(MeasuredRay {
            origin,
            direction,
            distance_mm,
            sigma_mm,
        })
    }

    /// Each segment matched by shape to the triangulated points near its markers: a match of
    /// at least `segment_match_min` markers labels them with their points (taking the
    /// points from any other marker) and unlabels its other members.
    fn match_segments(
        &mut self,
        current: &[Vec3; MARKER_COUNT],
        cloud: &[CloudPoint],
        camera_centres_world_mm: &[Option<Vec3>; MAX_CAMERAS],
    ) -> u16 {
        let c = self.config;
        let gate2 = c.segment_match_gate_mm * c.segment_match_gate_mm;
        let mut matched_segments = 0;
        if c.segment_match_ray_gate_mm > 0.0 {
            self.collect_rays(cloud, camera_centres_world_mm);
        } else {
            self.rays.clear();
        }
        for segment in 0..JOINT_COUNT {
            let mut members = [0usize; segment::MAX_MEMBERS];
            let mut template = [Vec3::ZERO; segment::MAX_MEMBERS];
            let mut predicted = [Vec3::ZERO; segment::MAX_MEMBERS];
            let mut m = 0;
            for i in segment_members(segment).take(segment::MAX_MEMBERS) {
                members[m] = i;
                template[m] = self.subject_mm[i];
                predicted[m] = current[i];
                m += 1;
            }
            if m < 3 {
                continue;
            }
            let mut which = [0u8; segment::MAX_CANDIDATES];
            let mut points = [Vec3::ZERO; segment::MAX_CANDIDATES];
            let mut n = 0;
            for (k, t) in self.triangulated.iter().enumerate() {
                let near = predicted[..m]
                    .iter()
                    .any(|p| p.distance_squared(t.position_world_mm) < gate2);
                if near && n < segment::MAX_CANDIDATES {
                    which[n] = k as u8;
                    points[n] = t.position_world_mm;
                    n += 1;
                }
            }
            // The rays passing within the gate of the segment's places.
            let mut rays: HVec<segment::Ray, MATCH_RAYS> = HVec::new();
            for r in &self.rays {
                let gate = c.segment_match_gate_mm;
                if predicted[..m].iter().any(|p| r.off_line_mm(*p) < gate) {
                    // Past MATCH_RAYS the rest are left out.
                    let _ = rays.push(*r);
                }
            }
            let Some(found) = segment::match_segment(
                &template[..m],
                &predicted[..m],
                &points[..n],
                c.segment_match_tolerance_mm,
                c.segment_match_share,
                c.segment_residual_mm,
                c.segment_match_gate_mm,
                (0.8, 1.25),
                &rays,
                c.segment_match_ray_gate_mm,
            ) else {
                continue;
            };
            let with_rays = found.inliers >= 3
                && c.segment_match_ray_min > 0
                && found.rays_hit >= c.segment_match_ray_min;
            if found.inliers < c.segment_match_min && !with_rays {
                continue;
            }
            matched_segments += 1;
            for (slot, &i) in members[..m].iter().enumerate() {
                match found.points[slot] {
                    Some(local) => {
                        let k = which[local as usize];
                        for (other, l) in self.label.iter_mut().enumerate() {
                            if *l == Some(k) && other != i {
                                *l = None;
                                self.fixed[other] = false;
                            }
                        }
                        self.label[i] = Some(k);
                    }
                    None => {
                        self.label[i] = None;
                        self.fixed[i] = false;
                    }
                }
            }
        }
        matched_segments
    }

    /// Each segment with enough labelled markers: its template fitted to them (a marker far
    /// off its place loses its label and the fit is made again without it, once); its
    /// other markers and its fixed joints ([`SEGMENT_JOINTS`]) take their places in the fit
    /// (a joint on several fitted segments: their mean, weighted by the inverse square of
    /// their spreads, and with `joint_model_sigma_mm` weighed with its place in
    /// `before_fits`, the joints before the first pass's fits).
    fn fit_segments(
        &mut self,
        cloud: &[CloudPoint],
        camera_centres_world_mm: &[Option<Vec3>; MAX_CAMERAS],
        markers: &mut [Vec3; MARKER_COUNT],
        joints: &mut [Vec3; JOINT_COUNT],
        before_fits: &[Vec3; JOINT_COUNT],
        stats: &mut RefineStats,
    ) -> [Option<Similarity>; JOINT_COUNT] {
        let min = self.config.segment_min_markers as usize;
        // Where each marker was measured: its triangulated point, or (`segment_rays`) where
        // ray tracking put it on one camera's ray.
        let mut measured: [Option<Vec3>; MARKER_COUNT] =
            core::array::from_fn(|i| match self.label[i] {
                Some(t) => Some(self.triangulated[t as usize].position_world_mm),
                None if self.config.segment_rays && self.ray_mask[i] != 0 => Some(markers[i]),
                None => None,
            });
        // The markers measured on one camera's ray, which the fits' rounds take as rays.
        let cfg = self.config;
        let rays: [Option<MeasuredRay>; MARKER_COUNT] = core::array::from_fn(|i| {
            (cfg.segment_fit_ray_rounds > 0)
                .then(|| self.measured_ray(i, markers, camera_centres_world_mm))
                .flatten()
        });
        // Where a fit's `place` for marker `i` measured at `at` is measured: on its ray near
        // that place, or `at`.
        let toward = |i: usize, place: Vec3, at: Vec3| -> Vec3 {
            rays[i].map_or(at, |r| r.towards(place, cfg.segment_fit_ray_sigma_mm))
        };
        let residual = |i: usize, place: Vec3, at: Vec3| -> f32 {
            match rays[i] {
                Some(r)
                    if ((place - r.origin).dot(r.direction) - r.distance_mm).abs()
                        > cfg.depth_gate_sigmas * r.sigma_mm =>
                {
                    f32::INFINITY
                }
                _ => place.distance(toward(i, place, at)),
            }
        };
        let mut fits = [None; JOINT_COUNT];
        for (segment, fit_slot) in fits.iter_mut().enumerate() {
            let mut excluded = None;
            for _attempt in 0..2 {
                // A segment's members: at most `segment::MAX_MEMBERS` (the tables' largest).
                let gathered: HVec<(usize, Vec3, Vec3), { segment::MAX_MEMBERS }> =
                    segment_members(segment)
                        .filter(|&i| excluded != Some(i))
                        .filter_map(|i| Some((i, self.subject_mm[i], measured[i]?)))
                        .take(segment::MAX_MEMBERS)
                        .collect();
                if gathered.len() < min.max(3) {
                    break;
                }
                let members = gathered.iter().copied();
                let pairs = members.clone().map(|(_, t, at)| (t, at));
                let Some(mut fit) = segment::fit_similarity(pairs, cfg.segment_scale) else {
                    break;
                };
                if members.clone().any(|(i, _, _)| rays[i].is_some()) {
                    for _round in 0..cfg.segment_fit_ray_rounds {
                        let last = fit;
                        let pairs = members
                            .clone()
                            .map(|(i, t, at)| (t, toward(i, last.apply(t), at)));
                        match segment::fit_similarity(pairs, cfg.segment_scale) {
                            Some(f) => fit = f,
                            None => break,
                        }
                        // Settled: no place moved a tenth of a millimetre.
                        if members
                            .clone()
                            .all(|(_, t, _)| fit.apply(t).distance_squared(last.apply(t)) < 0.01)
                        {
                            break;
                        }
                    }
                }
                let mut worst = (0.0f32, 0usize);
                for (i, t, at) in members {
                    let r = residual(i, fit.apply(t), at);
                    if r > worst.0 {
                        worst = (r, i);
                    }
                }
                if worst.0 <= cfg.segment_residual_mm {
                    *fit_slot = Some(fit);
                    break;
                }
                if excluded.is_some() {
                    break;
                }
                excluded = Some(worst.1);
            }
            // The ray markers of a fit where it measures them, on their rays.
            if let Some(fit) = *fit_slot {
                for i in segment_members(segment).filter(|&i| excluded != Some(i)) {
                    if let (Some(_), Some(at)) = (rays[i], measured[i]) {
                        let place = toward(i, fit.apply(self.subject_mm[i]), at);
                        measured[i] = Some(place);
                        markers[i] = place;
                    }
                }
            }
            if let (Some(_), Some(i)) = (*fit_slot, excluded) {
                self.label[i] = None;
                self.fixed[i] = false;
                self.ray_mask[i] = 0;
                measured[i] = None;
                stats.segment_dropped += 1;
            }
        }
        // Each unfitted segment's template fitted to where its markers are now: step 8's
        // places for the rays and step 9's shapes.
        let mut rigid = [None; JOINT_COUNT];
        if self.config.segment_rigidify || self.config.segment_ray_gate_mm > 0.0 {
            for (segment, slot) in rigid.iter_mut().enumerate() {
                if fits[segment].is_some() {
                    continue;
                }
                // Fitted in the last frame set and measured in some markers now: that fit's
                // turn and scale, moved onto the measured markers; otherwise the template
                // fitted to where the markers are.
                let held = self.last_fit[segment]
                    .filter(|_| self.config.segment_hold)
                    .and_then(|last| {
                        let (mut n, mut offset) = (0.0, Vec3::ZERO);
                        for i in segment_members(segment) {
                            if let Some(at) = measured[i] {
                                offset += at - last.apply(self.subject_mm[i]);
                                n += 1.0;
                            }
                        }
                        (n > 0.0).then(|| Similarity {
                            translation: last.translation + offset / n,
                            ..last
                        })
                    });
                *slot = held.or_else(|| {
                    let members =
                        segment_members(segment).map(|i| (self.subject_mm[i], markers[i]));
                    if members.clone().count() >= 3 {
                        segment::fit_similarity(members, self.config.segment_scale)
                    } else {
                        None
                    }
                });
            }
        }
        if self.config.segment_ray_gate_mm > 0.0 {
            for segment in 0..JOINT_COUNT {
                let Some(mut prior) = rigid[segment] else {
                    continue;
                };
                let mut gate_mm = self.config.segment_ray_gate_mm;
                let mut sigma_mm = self.config.segment_ray_sigma_mm;
                if let Some(hinged) =
                    self.hinge(segment, &prior, &measured, cloud, camera_centres_world_mm)
                {
                    prior = hinged;
                    gate_mm = self.config.segment_hinge_gate_mm;
                    sigma_mm = self.config.segment_hinge_sigma_mm;
                }
                if let Some(fit) = self.complete_with_rays(
                    segment,
                    &prior,
                    (gate_mm, sigma_mm),
                    &measured,
                    cloud,
                    camera_centres_world_mm,
                    markers,
                ) {
                    fits[segment] = Some(fit);
                    rigid[segment] = None;
                    stats.segments_with_rays += 1;
                }
            }
        }
        for (i, m) in markers.iter_mut().enumerate() {
            if self.label[i].is_some() || self.ray_mask[i] != 0 {
                continue;
            }
            let segment = MARKER_SEGMENT[i] as usize;
            let shape = rigid[segment].filter(|_| self.config.segment_rigidify);
            if let Some(fit) = fits[segment].or(shape) {
                *m = fit.apply(self.subject_mm[i]);
            }
        }
        let mut sum = [Vec3::ZERO; JOINT_COUNT];
        let mut weight = [0.0f32; JOINT_COUNT];
        for sj in SEGMENT_JOINTS {
            let Some(fit) = fits[sj.segment as usize] else {
                continue;
            };
            if sj.spread_mm > self.config.segment_joint_spread_mm {
                continue;
            }
            let w = 1.0 / (sj.spread_mm * sj.spread_mm).max(1.0);
            sum[sj.joint as usize] += fit.apply(Vec3::from(sj.template_mm)) * w;
            weight[sj.joint as usize] += w;
        }
        let before = *joints;
        let model_sigma_mm = if self.camera_lost() {
            self.config.joint_model_sigma_lost_mm
        } else {
            self.config.joint_model_sigma_mm
        };
        let model_weight = if model_sigma_mm > 0.0 {
            1.0 / (model_sigma_mm * model_sigma_mm)
        } else {
            0.0
        };
        for (((j, s), w), prior) in joints
            .iter_mut()
            .zip(sum)
            .zip(weight)
            .zip(before_fits.iter().copied())
        {
            if w > 0.0 {
                *j = if prior.is_finite() {
                    (s + prior * model_weight) / (w + model_weight)
                } else {
                    s / w
                };
            }
        }
        if self.config.segment_joint_field {
            let inv = 1.0 / (2.0 * self.config.field_scale_mm * self.config.field_scale_mm);
            let moved = *joints;
            for (j, joint) in joints.iter_mut().enumerate() {
                // A joint the model left unknown stays so, and lends no displacement.
                if weight[j] > 0.0 || !before[j].is_finite() {
                    continue;
                }
                let mut sum = Vec3::ZERO;
                let mut wsum = 0.0;
                for k in 0..JOINT_COUNT {
                    if weight[k] == 0.0 || !before[k].is_finite() {
                        continue;
                    }
                    let d2 = before[j].distance_squared(before[k]);
                    let w = exp(-d2 * inv);
                    sum += (moved[k] - before[k]) * w;
                    wsum += w;
                }
                if wsum > 0.0 {
                    *joint += sum / (wsum + self.config.field_shrink).max(1e-12);
                }
            }
        }
        stats.segments = fits.iter().filter(|f| f.is_some()).count() as u16;
        fits
    }

    /// A segment not fitted but measured in one or two markers: its other markers take the
    /// unused single-camera rays passing nearest their places in `prior` (within
    /// `segment_ray_gate_mm`, cheapest first), each placed on its ray between that place
    /// (`segment_ray_sigma_mm`) and the measured depth; with three or more in all, and
    /// every one within `segment_residual_mm` of its place in their fit, the fit stands
    /// (the ray markers keep their places and their cameras, the points are used).
    #[allow(clippy::too_many_arguments)]
    fn complete_with_rays(
        &mut self,
        segment: usize,
        prior: &Similarity,
        (gate_mm, sigma_mm): (f32, f32),
        measured: &[Option<Vec3>; MARKER_COUNT],
        cloud: &[CloudPoint],
        camera_centres_world_mm: &[Option<Vec3>; MAX_CAMERAS],
        markers: &mut [Vec3; MARKER_COUNT],
    ) -> Option<Similarity> {
        if !segment_members(segment).any(|i| measured[i].is_some()) {
            return None;
        }
        self.pairings.clear();
        let n = cloud.len().min(self.used.len());
        for i in segment_members(segment).filter(|&i| measured[i].is_none()) {
            let at = prior.apply(self.subject_mm[i]);
            // Past the pairings' room (MARKER_COUNT * MAX_TRIANGULATED) one is left out.
            let _ = self.push_ray_pairings(i, at, gate_mm, &cloud[..n], camera_centres_world_mm);
        }
        if self.pairings.is_empty() {
            return None;
        }
        let mut taken = self.used;
        cheapest_first(&mut self.pairings, &mut [false; MARKER_COUNT], &mut taken);
        let mut on_ray = [None; MARKER_COUNT];
        for p in &self.pairings {
            let (i, point) = (p.marker as usize, &cloud[p.point as usize]);
            let Some(ray) = ray_of(point, camera_centres_world_mm) else {
                continue;
            };
            let at = prior.apply(self.subject_mm[i]);
            let placed = self.on_ray(ray, at, sigma_mm);
            on_ray[i] = Some((placed, p.point, point.camera_mask));
        }
        let members = segment_members(segment).filter_map(|i| {
            measured[i]
                .or(on_ray[i].map(|r| r.0))
                .map(|at| (self.subject_mm[i], at))
        });
        if members.clone().count() < 3 {
            return None;
        }
        let fit = segment::fit_similarity(members.clone(), self.config.segment_scale)?;
        if members
            .into_iter()
            .any(|(t, at)| fit.apply(t).distance(at) > self.config.segment_ray_residual_mm)
        {
            return None;
        }
        for (i, r) in on_ray.iter().enumerate() {
            if let Some((at, k, mask)) = r {
                markers[i] = *at;
                self.ray_mask[i] = *mask;
                self.used[*k as usize] = true;
            }
        }
        Some(fit)
    }

    /// A segment measured in exactly two markers: its pose turned about them to put its
    /// others on the unused single-camera rays ([`segment::hinge_fit`], `prior` the pose
    /// nearest which it turns); `None` otherwise or where no turn does.
    fn hinge(
        &mut self,
        segment: usize,
        prior: &Similarity,
        measured: &[Option<Vec3>; MARKER_COUNT],
        cloud: &[CloudPoint],
        camera_centres_world_mm: &[Option<Vec3>; MAX_CAMERAS],
    ) -> Option<Similarity> {
        let c = self.config;
        if c.segment_hinge_gate_mm <= 0.0 {
            return None;
        }
        let mut ends = [(Vec3::ZERO, Vec3::ZERO); 2];
        let mut others = [Vec3::ZERO; segment::MAX_MEMBERS];
        let (mut n_ends, mut n_others) = (0, 0);
        for i in segment_members(segment) {
            let t = self.subject_mm[i];
            match measured[i] {
                Some(at) if n_ends < 2 => {
                    ends[n_ends] = (t, at);
                    n_ends += 1;
                }
                Some(_) => return None,
                None if n_others < others.len() => {
                    others[n_others] = t;
                    n_others += 1;
                }
                None => {}
            }
        }
        if n_ends != 2 || n_others == 0 {
            return None;
        }
        self.collect_rays(cloud, camera_centres_world_mm);
        let search = segment::TurnSearch {
            gate_mm: c.segment_hinge_gate_mm,
            prior_mm_per_rad: c.segment_hinge_prior_mm_per_rad,
            scale_range: (0.8, 1.25),
            with_scale: c.segment_scale,
            min_on_rays: c.segment_hinge_min_rays as usize,
        };
        segment::hinge_fit(ends, &others[..n_others], &self.rays, prior, &search)
    }

    /// The rays of the cloud's single-camera points not used yet, into `self.rays`, each
    /// from its measured depth give or take `depth_gate_sigmas` depth errors.
    fn collect_rays(
        &mut self,
        cloud: &[CloudPoint],
        camera_centres_world_mm: &[Option<Vec3>; MAX_CAMERAS],
    ) {
        self.rays.clear();
        let n = cloud.len().min(self.used.len());
        for (k, p) in cloud[..n].iter().enumerate() {
            if self.used[k] {
                continue;
            }
            let Some((_, o, u, measured)) = ray_of(p, camera_centres_world_mm) else {
                continue;
            };
            let spread = self.config.depth_gate_sigmas * self.depth_sigma_mm(measured);
            // Room for every cloud point: cannot fail.
            let _ = self.rays.push(segment::Ray {
                origin: o,
                direction: u,
                near_mm: (measured - spread).max(0.0),
                far_mm: measured + spread,
            });
        }
    }

    /// Pairs the current markers with the triangulated points, closest first.
    fn label_round(&mut self, current: &[Vec3; MARKER_COUNT], gate_mm: f32) -> u16 {
        self.pairings.clear();
        let mut point_taken = [false; MAX_TRIANGULATED];
        if self.singles_released {
            // A single-camera point a ray step took since is not a label's any more.
            let labelled = self.labelled_points();
            for k in self.first_single..self.triangulated.len() {
                point_taken[k] = self.used[self.single_cloud[k] as usize] && !labelled[k];
            }
        }
        for i in 0..MARKER_COUNT {
            match self.label[i] {
                Some(k) if self.fixed[i] => point_taken[k as usize] = true,
                _ => self.label[i] = None,
            }
        }
        let gate2 = gate_mm * gate_mm;
        for (i, m) in current.iter().enumerate() {
            if self.fixed[i] {
                continue;
            }
            for (k, t) in self.triangulated.iter().enumerate() {
                let d2 = m.distance_squared(t.position_world_mm);
                if d2 < gate2 && !point_taken[k] {
                    // Capacity MARKER_COUNT * MAX_TRIANGULATED: cannot fail.
                    let _ = self.pairings.push(Pairing {
                        cost_mm: sqrt(d2) + self.visibility_cost_mm(i, t.camera_mask),
                        marker: i as u8,
                        point: k as u8,
                    });
                }
            }
        }
        let mut marker_taken = self.fixed;
        cheapest_first(&mut self.pairings, &mut marker_taken, &mut point_taken);
        for p in &self.pairings {
            self.label[p.marker as usize] = Some(p.point);
        }
        self.labelled_count()
    }

    /// The single-camera points no marker is labelled with go back to the ray steps.
    fn release_singles(&mut self) {
        let labelled = self.labelled_points();
        for (k, l) in labelled
            .iter()
            .enumerate()
            .take(self.triangulated.len())
            .skip(self.first_single)
        {
            self.used[self.single_cloud[k] as usize] = *l;
        }
        self.singles_released = true;
    }

    /// Per triangulated point: some marker is labelled with it.
    fn labelled_points(&self) -> [bool; MAX_TRIANGULATED] {
        let mut labelled = [false; MAX_TRIANGULATED];
        for k in self.label.iter().flatten() {
            labelled[*k as usize] = true;
        }
        labelled
    }

    /// Markers labelled with a triangulated point now.
    fn labelled_count(&self) -> u16 {
        self.label.iter().filter(|l| l.is_some()).count() as u16
    }

    /// The visibility prior's part of pairing marker `i` with a point the cameras of `mask`
    /// saw (0 where a camera's direction from the body is not known).
    fn visibility_cost_mm(&self, marker: usize, mask: u8) -> f32 {
        if self.config.visibility_weight_mm == 0.0 {
            return 0.0;
        }
        let mut p = 1.0;
        let mut bits = mask;
        while bits != 0 {
            let c = bits.trailing_zeros() as usize;
            bits &= bits - 1;
            match self.yaw_bin.get(c).copied().flatten() {
                Some(b) => p *= VISIBILITY[marker][b as usize],
                None => return 0.0,
            }
        }
        -self.config.visibility_weight_mm * libm::logf(p + self.config.visibility_floor)
    }

    /// The labelled markers' displacements, weighted by their body distances to the point
    /// being moved (`distances_mm[k]`: its mean distance from marker `k`).
    fn field(&self, distances_mm: &[f32; MARKER_COUNT], shrink: f32) -> Vec3 {
        let mut sum = Vec3::ZERO;
        let mut weight = 0.0;
        for (k, t, w) in self.labelled_weights(distances_mm) {
            sum += (self.triangulated[t as usize].position_world_mm - self.predicted[k]) * w;
            weight += w;
        }
        sum / (weight + shrink).max(1e-12)
    }

    /// Each labelled marker (its index and its triangulated point's) with its weight in
    /// the field for a point at `distances_mm` from the markers on the body: a Gaussian
    /// of `field_scale_mm`.
    fn labelled_weights<'a>(
        &'a self,
        distances_mm: &'a [f32; MARKER_COUNT],
    ) -> impl Iterator<Item = (usize, u8, f32)> + 'a {
        let inv = 1.0 / (2.0 * self.config.field_scale_mm * self.config.field_scale_mm);
        self.label.iter().enumerate().filter_map(move |(k, l)| {
            let d = distances_mm[k];
            l.map(|t| (k, t, exp(-d * d * inv)))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn centres() -> [Option<Vec3>; MAX_CAMERAS] {
        let mut c = [None; MAX_CAMERAS];
        c[0] = Some(Vec3::new(0.0, 1800.0, 2000.0));
        c[1] = Some(Vec3::new(2000.0, 1800.0, 0.0));
        c[2] = Some(Vec3::new(0.0, 1800.0, -2000.0));
        c[3] = Some(Vec3::new(-2000.0, 1800.0, 0.0));
        c
    }

    /// A camera's observation of `truth`: on the exact ray, `depth_error_mm` too far.
    fn seen(camera: usize, truth: Vec3, depth_error_mm: f32) -> CloudPoint {
        let o = centres()[camera].unwrap_or(Vec3::ZERO);
        let u = (truth - o).normalize();
        CloudPoint {
            position_world_mm: truth + u * depth_error_mm,
            camera_mask: 1 << camera,
            observation_count: 1,
        }
    }

    #[test]
    fn two_noisy_depths_on_exact_rays_triangulate_to_the_marker() {
        let truth = Vec3::new(100.0, 1200.0, -50.0);
        let cloud = [seen(0, truth, 45.0), seen(1, truth, -60.0)];
        let mut r = Refiner::new(RefineConfig::default());
        let s = r.triangulate(&cloud, &centres());
        assert_eq!(s.triangulated, 1);
        let t = r.triangulated()[0];
        assert!(t.position_world_mm.distance(truth) < 0.01, "{t:?}");
        assert_eq!(t.camera_mask, 0b11);
    }

    #[test]
    fn rays_that_miss_or_depths_that_disagree_are_not_a_marker() {
        let a = Vec3::new(0.0, 1000.0, 0.0);
        let mut r = Refiner::new(RefineConfig::default());
        // Rays 20 mm apart at their closest approach.
        let cloud = [seen(0, a, 0.0), seen(1, a + Vec3::new(0.0, 20.0, 0.0), 0.0)];
        assert_eq!(r.triangulate(&cloud, &centres()).triangulated, 0);
        // The rays meet, but one measured distance is 400 mm off (far beyond 3 sigma).
        let cloud = [seen(0, a, 0.0), seen(1, a, 400.0)];
        assert_eq!(r.triangulate(&cloud, &centres()).triangulated, 0);
        // Two points of one camera never pair; nor do points of a camera without a centre.
        let cloud = [seen(0, a, 0.0), seen(0, a, 30.0)];
        assert_eq!(r.triangulate(&cloud, &centres()).triangulated, 0);
        let mut missing = centres();
        missing[1] = None;
        let cloud = [seen(0, a, 0.0), seen(1, a, 0.0)];
        assert_eq!(r.triangulate(&cloud, &missing).triangulated, 0);
    }

    #[test]
    fn a_camera_silent_for_camera_lost_sets_sets_widens_the_near_single_camera_cap() {
        // Camera 0's point 1.97 m away: a depth error of 70 mm, over the 50 mm cap and
        // under the 100 mm one of a lost camera. Cameras 1 and 2 give points too far to
        // count either way (128 and 147 mm); camera 3 gives none of its own.
        let far0 = seen(0, Vec3::new(0.0, 1000.0, 200.0), 0.0);
        let far1 = seen(1, Vec3::new(-600.0, 1000.0, 0.0), 0.0);
        let far2 = seen(2, Vec3::new(0.0, 1000.0, 800.0), 0.0);
        let own3 = seen(3, Vec3::new(600.0, 1000.0, 0.0), 0.0);
        // A point fused from cameras 1 and 3 is not camera 3's own.
        let fused = CloudPoint {
            camera_mask: 0b1010,
            ..seen(1, Vec3::new(-500.0, 900.0, 100.0), 0.0)
        };
        let refine_with =
            |r: &mut Refiner, cloud: &[CloudPoint], centres_now: &[Option<Vec3>; MAX_CAMERAS]| {
                let mut markers = [Vec3::new(0.0, 1000.0, 0.0); MARKER_COUNT];
                let mut joints = [Vec3::new(0.0, 1000.0, 0.0); JOINT_COUNT];
                r.refine(cloud, centres_now, &mut markers, &mut joints, true)
            };
        let run = |r: &mut Refiner, cloud: &[CloudPoint]| refine_with(r, cloud, &centres());
        let config = RefineConfig::default();
        assert_eq!(config.camera_lost_sets, 10);
        let mut r = Refiner::new(config);
        let without3 = [far0, far1, far2, fused];
        for set in 1..10 {
            let s = run(&mut r, &without3);
            assert_eq!((s.single_camera, s.camera_lost()), (0, false), "set {set}");
        }
        // The tenth set without camera 3: it is lost, and the far point counts.
        let s = run(&mut r, &without3);
        assert_eq!((s.single_camera, s.camera_lost()), (1, true));
        assert!(r.camera_lost());
        let s = run(&mut r, &without3);
        assert_eq!((s.single_camera, s.camera_lost()), (1, true));
        // Camera 3 back with one point of its own: the 50 mm cap again, and a new count.
        let s = run(&mut r, &[far0, far1, far2, own3]);
        assert_eq!((s.single_camera, s.camera_lost()), (0, false));
        for _ in 1..10 {
            assert!(!run(&mut r, &without3).camera_lost());
        }
        assert!(run(&mut r, &without3).camera_lost());
        // The count of lost cameras, and the evidence cells' lost bin: one camera lost, then
        // two (camera 2 silent too: only its fused point is left), none after both return.
        let lost_bin = |r: &Refiner| {
            let bins: [usize; 2] = [
                r.joint_evidence(0) / JOINT_CELLS_PER_FRAME_BIN,
                r.marker_evidence(0) / MARKER_CELLS_PER_FRAME_BIN,
            ];
            bins.map(|b| b / EVIDENCE_LABELLED_BINS)
        };
        assert_eq!((r.cameras_lost(), lost_bin(&r)), (1, [1, 1]));
        let fused2 = CloudPoint {
            camera_mask: 0b0110,
            ..far2
        };
        let without23 = [far0, far1, fused2, fused];
        for set in 1..10 {
            let s = run(&mut r, &without23);
            assert_eq!((s.cameras_lost, r.cameras_lost()), (1, 1), "set {set}");
        }
        let s = run(&mut r, &without23);
        assert_eq!((s.camera_lost(), s.cameras_lost), (true, 2));
        assert_eq!(lost_bin(&r), [2, 2]);
        let s = run(&mut r, &[far0, far1, far2, own3]);
        assert_eq!(
            (s.camera_lost(), s.cameras_lost, lost_bin(&r)),
            (false, 0, [0, 0])
        );
        // Camera 3 gone from the frame sets (no frame, so no centre) is lost all the same.
        let mut three = centres();
        three[3] = None;
        let mut r = Refiner::new(RefineConfig::default());
        run(&mut r, &[far0, far1, far2, own3]);
        for set in 1..=10 {
            let s = refine_with(&mut r, &without3, &three);
            assert_eq!(s.camera_lost(), set == 10, "set {set}");
        }
        // Camera 3 missing from the start, but named the rig's (the calibration's): lost
        // after ten sets all the same.
        let mut r = Refiner::new(RefineConfig::default());
        r.add_rig_cameras(1 << 3);
        for set in 1..=10 {
            let s = refine_with(&mut r, &without3, &three);
            assert_eq!(s.camera_lost(), set == 10, "set {set}");
        }
        // A camera that never had a centre, nor was named, is not the rig's: never lost. Nor
        // with the count off.
        let mut r = Refiner::new(RefineConfig {
            camera_lost_sets: 0,
            ..RefineConfig::default()
        });
        for _ in 0..20 {
            assert_eq!(run(&mut r, &without3).single_camera, 0);
        }
        let mut r = Refiner::new(RefineConfig::default());
        for _ in 0..20 {
            let s = refine_with(&mut r, &without3, &three);
            assert_eq!((s.single_camera, s.camera_lost()), (0, false));
        }
    }

    #[test]
    fn each_point_joins_one_marker_the_closest_pair_first() {
        let a = Vec3::new(0.0, 1000.0, 0.0);
        let b = Vec3::new(300.0, 900.0, 200.0);
        let cloud = [
            seen(0, a, 10.0),
            seen(1, a, -10.0),
            seen(2, a, 5.0),
            seen(1, b, 20.0),
            seen(3, b, 0.0),
        ];
        let mut r = Refiner::new(RefineConfig::default());
        let s = r.triangulate(&cloud, &centres());
        // a: one pair of its three rays (the third point is left over), b: one.
        assert_eq!(s.triangulated, 2);
        for t in r.triangulated() {
            let d = t
                .position_world_mm
                .distance(a)
                .min(t.position_world_mm.distance(b));
            assert!(d < 0.01, "{t:?}");
        }
    }

    #[test]
    fn labelled_markers_take_their_measured_places_and_their_limb_follows() {
        let truth: [Vec3; MARKER_COUNT] = core::array::from_fn(|i| {
            Vec3::new(
                (i % 7) as f32 * 60.0 - 180.0,
                600.0 + (i / 7) as f32 * 90.0,
                (i % 3) as f32 * 40.0,
            )
        });
        // The model put the whole body 40 mm off along x.
        let offset = Vec3::new(40.0, 0.0, 0.0);
        let mut markers = truth.map(|m| m + offset);
        let joint_truth = Vec3::new(0.0, 735.0, 40.0);
        let mut joints = [joint_truth + offset; JOINT_COUNT];
        // Cameras 0 and 1 both saw the left leg's markers.
        let leg = [
            "LTHI", "LKNE", "LKNI", "LSHN", "LANK", "LHEL", "LMT1", "LMT5", "LTOE",
        ]
        .map(|l| crate::body::marker_index(l).unwrap_or(0));
        let mut cloud: HVec<CloudPoint, 32> = HVec::new();
        for (n, &i) in leg.iter().enumerate() {
            let _ = cloud.push(seen(0, truth[i], 30.0 - n as f32));
            let _ = cloud.push(seen(1, truth[i], n as f32 - 25.0));
        }
        let mut r = Refiner::new(RefineConfig::default());
        let s = r.refine(&cloud, &centres(), &mut markers, &mut joints, false);
        assert_eq!((s.triangulated, s.labelled), (9, 9));
        for &i in &leg {
            assert!(markers[i].distance(truth[i]) < 0.01, "marker {i}");
            assert!(r.label_of(i).is_some());
        }
        // The left knee and ankle joints, on the measured limb, move most of the way back;
        // the right hand, far from it on the body, hardly moves, and neither does a right
        // arm marker.
        let before = offset.length();
        for j in [joint::LEFT_LEG, joint::LEFT_FOOT] {
            let e = joints[j].distance(joint_truth);
            assert!(e < 0.5 * before, "joint {j}: {e} mm");
        }
        let e = joints[joint::RIGHT_HAND].distance(joint_truth);
        assert!(e > 0.9 * before, "right hand: {e} mm");
        let relb = crate::body::marker_index("RELB").unwrap_or(0);
        assert!(markers[relb].distance(truth[relb]) > 0.9 * before);
        assert!(r.label_of(relb).is_none());
    }

    /// The left forearm's markers (the hand's are on it too) where its template says, turned
    /// and moved, and four of them seen by cameras 0 and 1: the pose, the forearm's
    /// members, every marker's true place, and the cloud.
    fn forearm_seen_by_two_cameras() -> (
        Similarity,
        HVec<usize, 8>,
        [Vec3; MARKER_COUNT],
        HVec<CloudPoint, 16>,
    ) {
        let pose = Similarity {
            rotation: glam::Quat::from_axis_angle(Vec3::new(0.3, 0.2, 1.0).normalize(), 1.1),
            scale: 1.03,
            translation: Vec3::new(400.0, 1200.0, 150.0),
        };
        let members: HVec<usize, 8> = segment_members(joint::LEFT_FORE_ARM).collect();
        assert!(members.len() >= 6);
        let truth: [Vec3; MARKER_COUNT] =
            core::array::from_fn(|i| pose.apply(Vec3::from(MARKER_TEMPLATE_MM[i])));
        let mut cloud: HVec<CloudPoint, 16> = HVec::new();
        for (n, &i) in members.iter().take(4).enumerate() {
            let _ = cloud.push(seen(0, truth[i], 20.0 - n as f32));
            let _ = cloud.push(seen(1, truth[i], n as f32 - 15.0));
        }
        (pose, members, truth, cloud)
    }

    #[test]
    fn four_measured_markers_of_a_segment_place_its_others_and_its_joints() {
        // The model put everything 30 mm off.
        let (pose, members, truth, cloud) = forearm_seen_by_two_cameras();
        let segment = joint::LEFT_FORE_ARM;
        let offset = Vec3::new(0.0, 30.0, 0.0);
        let mut markers = truth.map(|m| m + offset);
        let mut joints = [Vec3::new(0.0, 900.0, 0.0); JOINT_COUNT];
        let mut joint_truth = joints;
        for sj in SEGMENT_JOINTS
            .iter()
            .filter(|sj| sj.segment as usize == segment)
        {
            joint_truth[sj.joint as usize] = pose.apply(Vec3::from(sj.template_mm));
            joints[sj.joint as usize] = joint_truth[sj.joint as usize] + offset;
        }
        let mut r = Refiner::new(RefineConfig::default());
        let s = r.refine(&cloud, &centres(), &mut markers, &mut joints, false);
        assert_eq!((s.triangulated, s.labelled, s.segments), (4, 4, 1), "{s:?}");
        for &i in &members {
            let e = markers[i].distance(truth[i]);
            assert!(e < 1.0, "marker {i}: {e} mm");
        }
        for j in [joint::LEFT_FORE_ARM, joint::LEFT_HAND] {
            let e = joints[j].distance(joint_truth[j]);
            assert!(e < 1.0, "joint {j}: {e} mm");
        }
        // With segments off the unmeasured members only follow the field.
        let mut markers = truth.map(|m| m + offset);
        let mut r = Refiner::new(RefineConfig {
            segment_min_markers: 0,
            segment_match_min: 0,
            ..RefineConfig::default()
        });
        r.refine(&cloud, &centres(), &mut markers, &mut joints, false);
        let unmeasured = members[4..].iter().map(|&i| markers[i].distance(truth[i]));
        assert!(unmeasured.fold(0.0f32, f32::max) > 1.0);
    }

    #[test]
    fn what_placed_each_joint_and_marker_is_its_evidence_and_sets_its_confidence() {
        // Four of the left forearm's markers seen by cameras 0 and 1.
        let (_, members, truth, cloud) = forearm_seen_by_two_cameras();
        let mut markers = truth.map(|m| m + Vec3::new(0.0, 30.0, 0.0));
        let mut joints = [Vec3::new(0.0, 900.0, 0.0); JOINT_COUNT];
        let mut r = Refiner::new(RefineConfig::default());
        let s = r.refine(&cloud, &centres(), &mut markers, &mut joints, false);
        assert_eq!(s.segments, 1, "{s:?}");
        let placement = |i: usize| Placement::of_cell(r.marker_evidence(i));
        for &i in &members[..4] {
            assert_eq!(placement(i), Placement::TwoCameras, "marker {i}");
        }
        for &i in &members[4..] {
            assert_eq!(placement(i), Placement::SegmentFit, "marker {i}");
        }
        // A toe marker, far from the forearm on the body: guessed, nothing labelled near.
        let toe = (0..MARKER_COUNT)
            .find(|&i| usize::from(MARKER_SEGMENT[i]) == joint::RIGHT_TOE_BASE)
            .or_else(|| {
                (0..MARKER_COUNT).find(|&i| usize::from(MARKER_SEGMENT[i]) == joint::RIGHT_FOOT)
            });
        let Some(toe) = toe else {
            panic!("no right foot marker in the tables");
        };
        assert_eq!(r.marker_evidence(toe), UNSEEN_MARKER_CELL as usize);
        // The wrist: placed by the forearm's fit, with labelled markers near it; the right
        // ankle: neither.
        let wrist = r.joint_evidence(joint::LEFT_HAND);
        let fits = (wrist % JOINT_CELLS_PER_FRAME_BIN) / EVIDENCE_WEIGHT_BINS;
        assert!(fits >= 1, "cell {wrist}");
        assert!(wrist % EVIDENCE_WEIGHT_BINS >= 3, "cell {wrist}");
        assert_eq!(
            r.joint_evidence(joint::RIGHT_FOOT),
            UNSEEN_JOINT_CELL as usize
        );
        // The counted tables make those more confident than the unseen ones.
        assert!(r.joint_confidence(joint::LEFT_HAND) > r.joint_confidence(joint::RIGHT_FOOT) + 0.2);
        assert!(r.marker_confidence(members[0]) > r.marker_confidence(toe) + 0.2);
        // Four markers labelled in the whole set: the lowest frame bin, where even a marker
        // on two cameras' rays is less sure (the model may have put the labels on the wrong
        // points) than in a set that measured most of the body.
        assert!(r.marker_evidence(members[0]) < MARKER_CELLS_PER_FRAME_BIN);
        let in_a_measured_set = MARKER_CONFIDENCE[members[0]]
            [r.marker_evidence(members[0]) + 2 * MARKER_CELLS_PER_FRAME_BIN];
        assert!(f32::from(in_a_measured_set) / 255.0 > r.marker_confidence(members[0]));
        // A model output that is not finite: nothing is judged measured.
        markers[0] = Vec3::NAN;
        r.refine(&cloud, &centres(), &mut markers, &mut joints, false);
        assert_eq!(r.marker_evidence(members[0]), UNSEEN_MARKER_CELL as usize);
        assert_eq!(
            r.joint_evidence(joint::LEFT_HAND),
            UNSEEN_JOINT_CELL as usize
        );
        // The weight bins' edges.
        assert_eq!(
            [0.0, 0.05, 0.3, 4.0, 99.0].map(evidence_weight_bin),
            [0, 1, 2, 6, 6]
        );
    }

    #[test]
    fn fits_learn_where_this_subjects_markers_sit_and_place_the_unseen_ones_there() {
        // This subject's left forearm markers sit 5 mm off the training split's template,
        // each its own way; the arm turns and moves a little from frame set to frame set.
        let segment = joint::LEFT_FORE_ARM;
        let members: HVec<usize, 8> = segment_members(segment).collect();
        assert!(members.len() >= 6);
        let off = |i: usize| {
            let k = i as f32;
            Vec3::new(k.sin(), (2.0 * k).cos(), (3.0 * k).sin()).normalize() * 5.0
        };
        let subject: [Vec3; MARKER_COUNT] =
            core::array::from_fn(|i| Vec3::from(MARKER_TEMPLATE_MM[i]) + off(i));
        let pose = |k: usize| Similarity {
            rotation: glam::Quat::from_axis_angle(
                Vec3::new(0.3, 0.2, 1.0).normalize(),
                1.1 + 0.02 * k as f32,
            ),
            scale: 1.03,
            translation: Vec3::new(400.0 + 4.0 * k as f32, 1200.0, 150.0),
        };
        // Frame set `k`: the model 30 mm off; cameras 0 and 1 see the first `visible` members.
        let frame_set = |r: &mut Refiner, k: usize, visible: usize| {
            let truth: [Vec3; MARKER_COUNT] = core::array::from_fn(|i| pose(k).apply(subject[i]));
            let mut markers = truth.map(|m| m + Vec3::new(0.0, 30.0, 0.0));
            let mut joints = [Vec3::new(0.0, 900.0, 0.0); JOINT_COUNT];
            let mut cloud: HVec<CloudPoint, 16> = HVec::new();
            for (n, &i) in members.iter().take(visible).enumerate() {
                let _ = cloud.push(seen(0, truth[i], 20.0 - n as f32));
                let _ = cloud.push(seen(1, truth[i], n as f32 - 15.0));
            }
            let s = r.refine(&cloud, &centres(), &mut markers, &mut joints, k > 0);
            assert_eq!(s.segments, 1, "frame set {k}: {s:?}");
            // The worst error of the members no camera saw.
            members[visible..]
                .iter()
                .map(|&i| markers[i].distance(truth[i]))
                .fold(0.0f32, f32::max)
        };
        let mut learning = Refiner::new(RefineConfig::default());
        let mut not = Refiner::new(RefineConfig {
            subject_min_markers: 0,
            ..RefineConfig::default()
        });
        for k in 0..12 {
            frame_set(&mut learning, k, members.len());
            frame_set(&mut not, k, members.len());
        }
        // Now only four are seen: the others are placed where this subject has them.
        let learnt = frame_set(&mut learning, 12, 4);
        let template = frame_set(&mut not, 12, 4);
        assert!(learnt < 1.0, "{learnt} mm after learning");
        assert!(
            template > 3.0,
            "{template} mm with the training split's template"
        );
        // The learnt template keeps the training split's place, turn and size.
        let spread = |t: &dyn Fn(usize) -> Vec3| {
            let c = members.iter().map(|&i| t(i)).sum::<Vec3>() / members.len() as f32;
            (c, members.iter().map(|&i| t(i).distance(c)).sum::<f32>())
        };
        let (c_learnt, r_learnt) =
            spread(&|i| learning.subject_template_mm(i).unwrap_or(Vec3::NAN));
        let (c_train, r_train) = spread(&|i| Vec3::from(MARKER_TEMPLATE_MM[i]));
        assert!(c_learnt.distance(c_train) < 1.0, "{c_learnt} {c_train}");
        assert!(
            (r_learnt - r_train).abs() < 0.02 * r_train,
            "{r_learnt} {r_train}"
        );
        // What was learnt, saved and loaded into a fresh refiner, places them as well.
        let saved = learning.subject();
        assert_eq!(saved.taught_markers(), members.len());
        let (taught, with_template) = saved.taught_segments();
        assert_eq!(taught, 1);
        assert!(with_template >= 9, "{with_template}");
        assert!(saved.largest_offset_mm() > 3.0 && saved.largest_offset_mm() < 8.0);
        assert!(
            members
                .iter()
                .all(|&i| saved.fits[i] > 0 && saved.fits[i] <= 50)
        );
        let mut loaded = Refiner::new(RefineConfig::default());
        loaded.set_subject(&saved).unwrap();
        assert_eq!(loaded.subject(), saved);
        let from_file = frame_set(&mut loaded, 12, 4);
        assert!(from_file < 1.0, "{from_file} mm with the loaded subject");
        // A new subject starts from the training split's template again.
        learning.forget_subject();
        assert_eq!(learning.subject(), SubjectCalibration::training());
        assert_eq!(
            learning.subject_template_mm(members[0]),
            Some(Vec3::from(MARKER_TEMPLATE_MM[members[0]]))
        );
        assert!(frame_set(&mut learning, 13, 4) > 3.0);
    }

    #[test]
    fn a_subject_calibration_that_cannot_be_this_layout_is_refused_and_changes_nothing() {
        let offset = |s: &SubjectCalibration, i: usize| {
            s.template_mm[i].distance(Vec3::from(MARKER_TEMPLATE_MM[i]))
        };
        let mut r = Refiner::new(RefineConfig {
            subject_max_fits: 20,
            ..RefineConfig::default()
        });
        let head = segment_members(joint::HEAD).next().unwrap();
        // The right upper arm has two markers: no template.
        let arm = segment_members(joint::RIGHT_ARM).next().unwrap();
        assert!(SubjectCalibration::has_template(head));
        assert!(!SubjectCalibration::has_template(arm));
        let mut good = SubjectCalibration::training();
        good.template_mm[head] += Vec3::new(0.0, 8.0, 0.0);
        good.fits[head] = 400;
        r.set_subject(&good).unwrap();
        // Fit counts past the average's length count as that length.
        assert_eq!(r.subject().fits[head], 20);
        // It is used aligned onto the training template: the part of the move a similarity
        // explains (here, most of a shift of the head's centre) is taken out; aligned again,
        // it stays.
        let aligned = good.aligned();
        assert_eq!(r.subject().template_mm, aligned.template_mm);
        let kept = offset(&aligned, head);
        assert!(kept > 1.0 && kept < 8.0, "{kept}");
        assert_eq!(aligned.aligned(), aligned);
        assert_eq!(
            SubjectCalibration::training().aligned(),
            SubjectCalibration::training()
        );
        let before = r.subject();
        let refused = |s: &SubjectCalibration| {
            let mut r2 = Refiner::new(RefineConfig::default());
            r2.set_subject(&before).unwrap();
            let e = r2.set_subject(s).unwrap_err();
            assert_eq!(r2.subject(), before, "{e:?} changed the subject");
            e
        };
        let mut far = good;
        far.template_mm[head] += Vec3::new(70.0, 0.0, 0.0);
        let e = refused(&far);
        assert!(
            matches!(e, SubjectError::TooFar { marker, .. } if marker == head),
            "{e:?}"
        );
        let mut text: heapless::String<256> = heapless::String::new();
        let _ = core::fmt::write(&mut text, format_args!("{e}"));
        assert!(text.contains(crate::body::MARKER_LABELS[head]), "{text}");
        assert!(text.contains("mm"), "{text}");
        let mut nan = good;
        nan.template_mm[head].x = f32::NAN;
        assert_eq!(refused(&nan), SubjectError::NotFinite { marker: head });
        let mut untemplated = good;
        untemplated.fits[arm] = 3;
        assert_eq!(
            refused(&untemplated),
            SubjectError::NoTemplate { marker: arm }
        );
        let mut moved = good;
        moved.template_mm[arm] += Vec3::ONE;
        assert_eq!(refused(&moved), SubjectError::NoTemplate { marker: arm });
    }

    #[test]
    fn a_joint_loosely_fixed_on_a_fitted_segment_is_weighed_with_the_model() {
        // The hips' markers measured by two cameras; the model put every joint 30 mm off.
        // Spine1 sits on the pelvis only loosely (spread about 20 mm): it goes about half
        // way from the model's place to the fit's, while the hips joint (spread about 6
        // mm) goes nearly all the way.
        let pose = Similarity {
            rotation: glam::Quat::from_axis_angle(Vec3::Y, 0.7),
            scale: 1.0,
            translation: Vec3::new(100.0, 1000.0, -50.0),
        };
        let truth: [Vec3; MARKER_COUNT] =
            core::array::from_fn(|i| pose.apply(Vec3::from(MARKER_TEMPLATE_MM[i])));
        let offset = Vec3::new(0.0, 0.0, 30.0);
        let mut cloud: HVec<CloudPoint, 16> = HVec::new();
        for (n, i) in segment_members(joint::HIPS).enumerate() {
            let _ = cloud.push(seen(0, truth[i], 10.0 - n as f32));
            let _ = cloud.push(seen(1, truth[i], n as f32 - 12.0));
        }
        let on_pelvis = |j: usize| {
            SEGMENT_JOINTS
                .iter()
                .find(|sj| usize::from(sj.segment) == joint::HIPS && usize::from(sj.joint) == j)
                .map(|sj| (pose.apply(Vec3::from(sj.template_mm)), sj.spread_mm))
        };
        let (Some((spine_fit, spine_spread)), Some((hips_fit, hips_spread))) =
            (on_pelvis(joint::SPINE1), on_pelvis(joint::HIPS))
        else {
            panic!("the pelvis places Spine1 and the hips joint");
        };
        assert!(spine_spread > 15.0 && hips_spread < 8.0);
        let run = |config: RefineConfig| {
            let mut markers = truth.map(|m| m + offset);
            let mut joints = [Vec3::new(0.0, 900.0, 0.0); JOINT_COUNT];
            joints[joint::SPINE1] = spine_fit + offset;
            joints[joint::HIPS] = hips_fit + offset;
            let mut r = Refiner::new(config);
            let s = r.refine(&cloud, &centres(), &mut markers, &mut joints, false);
            (s, joints[joint::SPINE1], joints[joint::HIPS])
        };
        // Without the fits the field moves the joints part of the way with the markers.
        let (_, spine_prior, hips_prior) = run(RefineConfig {
            segment_min_markers: 0,
            segment_match_min: 0,
            ..RefineConfig::default()
        });
        // The fits alone put both where the pelvis says.
        let (s, spine, hips) = run(RefineConfig {
            joint_model_sigma_mm: 0.0,
            ..RefineConfig::default()
        });
        assert!(s.segments >= 1, "{s:?}");
        assert!(spine.distance(spine_fit) < 0.5 && hips.distance(hips_fit) < 0.5);
        // Weighed with that place as a 20 mm error: in proportion to the spreads, in every
        // pass (`segment_passes`) with the same place.
        let (_, spine, hips) = run(RefineConfig {
            joint_model_sigma_mm: 20.0,
            ..RefineConfig::default()
        });
        let expect = |fit: Vec3, prior: Vec3, spread: f32| {
            fit + (prior - fit) * (spread * spread / (spread * spread + 400.0))
        };
        let spine_expected = expect(spine_fit, spine_prior, spine_spread);
        let hips_expected = expect(hips_fit, hips_prior, hips_spread);
        assert!(
            spine.distance(spine_expected) < 0.5,
            "{spine} {spine_expected}"
        );
        assert!(hips.distance(hips_expected) < 0.5, "{hips} {hips_expected}");
        assert!(
            spine.distance(spine_fit) > 0.3 * spine_prior.distance(spine_fit),
            "{spine} {spine_fit} {spine_prior}"
        );
        assert!(hips.distance(hips_fit) < 0.15 * hips_prior.distance(hips_fit));
        // While a camera is lost (cameras 2 and 3 give no point here: lost from the tenth
        // set on) the model's place weighs as `joint_model_sigma_lost_mm` instead (here 0:
        // the fits alone).
        let run_sets = |config: RefineConfig, sets: usize| {
            let mut r = Refiner::new(config);
            let mut last = None;
            for _ in 0..sets {
                let mut markers = truth.map(|m| m + offset);
                let mut joints = [Vec3::new(0.0, 900.0, 0.0); JOINT_COUNT];
                joints[joint::SPINE1] = spine_fit + offset;
                joints[joint::HIPS] = hips_fit + offset;
                let s = r.refine(&cloud, &centres(), &mut markers, &mut joints, false);
                last = Some((s, joints[joint::SPINE1], joints[joint::HIPS]));
            }
            last
        };
        let lost_alone = RefineConfig {
            joint_model_sigma_mm: 20.0,
            joint_model_sigma_lost_mm: 0.0,
            ..RefineConfig::default()
        };
        let Some((s, spine, _)) = run_sets(lost_alone, 9) else {
            panic!("no set refined");
        };
        assert!(
            !s.camera_lost() && spine.distance(spine_expected) < 0.5,
            "{s:?} {spine}"
        );
        let Some((s, spine, hips)) = run_sets(lost_alone, 10) else {
            panic!("no set refined");
        };
        assert_eq!((s.camera_lost(), s.cameras_lost), (true, 2));
        assert!(spine.distance(spine_fit) < 0.5 && hips.distance(hips_fit) < 0.5);
        assert_eq!(RefineConfig::default().joint_model_sigma_lost_mm, 10.0);
    }

    #[test]
    fn an_unmeasured_segment_keeps_its_shape_and_unmeasured_joints_follow_the_fitted_ones() {
        // The left forearm measured as above; the model's left foot markers off by 20 mm
        // each in a different direction (out of the foot's shape).
        let pose = Similarity {
            rotation: glam::Quat::from_axis_angle(Vec3::Y, 0.4),
            scale: 1.0,
            translation: Vec3::new(200.0, 900.0, 100.0),
        };
        let truth: [Vec3; MARKER_COUNT] =
            core::array::from_fn(|i| pose.apply(Vec3::from(MARKER_TEMPLATE_MM[i])));
        let noise = |i: usize| {
            let a = i as f32 * 2.3;
            Vec3::new(a.sin(), a.cos(), (0.5 * a).sin()).normalize() * 20.0
        };
        let mut markers: [Vec3; MARKER_COUNT] = core::array::from_fn(|i| truth[i] + noise(i));
        let arm: HVec<usize, 8> = segment_members(joint::LEFT_FORE_ARM).collect();
        let foot: HVec<usize, 8> = segment_members(joint::LEFT_FOOT).collect();
        assert!(foot.len() >= 4);
        let mut cloud: HVec<CloudPoint, 16> = HVec::new();
        for (n, &i) in arm.iter().take(4).enumerate() {
            let _ = cloud.push(seen(0, truth[i], 10.0 - n as f32));
            let _ = cloud.push(seen(1, truth[i], n as f32 - 5.0));
        }
        // The joints: the left elbow and hand 30 mm off, the left arm (the shoulder, which no
        // fit places) 150 mm above the elbow as far off the same way, the right foot far
        // from all of them, not moved.
        let mut joints = [Vec3::new(0.0, 900.0, 0.0); JOINT_COUNT];
        let placed = |j: usize| {
            SEGMENT_JOINTS
                .iter()
                .find(|sj| sj.segment as usize == joint::LEFT_FORE_ARM && sj.joint as usize == j)
                .map(|sj| pose.apply(Vec3::from(sj.template_mm)))
                .unwrap()
        };
        let (elbow, hand) = (placed(joint::LEFT_FORE_ARM), placed(joint::LEFT_HAND));
        let shoulder = elbow + Vec3::new(0.0, 150.0, 0.0);
        let off = Vec3::new(0.0, 0.0, 30.0);
        joints[joint::LEFT_FORE_ARM] = elbow + off;
        joints[joint::LEFT_HAND] = hand + off;
        joints[joint::LEFT_ARM] = shoulder + off;
        joints[joint::RIGHT_FOOT] = Vec3::new(-2000.0, 0.0, 0.0);
        // A joint the model left unknown: the fit places it, and it moves no other (its
        // displacement is unknown). One no fit places stays unknown.
        joints[joint::LEFT_HAND] = Vec3::NAN;
        joints[joint::HEAD] = Vec3::NAN;
        let mut r = Refiner::new(RefineConfig::default());
        r.refine(&cloud, &centres(), &mut markers, &mut joints, false);
        assert!(joints[joint::HEAD].is_nan());
        let shape_error = |m: &[Vec3; MARKER_COUNT]| {
            let mut worst = 0.0f32;
            for &a in &foot {
                for &b in &foot {
                    let want = truth[a].distance(truth[b]);
                    worst = worst.max((m[a].distance(m[b]) - want).abs());
                }
            }
            worst
        };
        let before: [Vec3; MARKER_COUNT] = core::array::from_fn(|i| truth[i] + noise(i));
        assert!(shape_error(&before) > 10.0);
        // The template fit keeps the shape to within its scale (within 3 % here).
        assert!(
            shape_error(&markers) < 0.03 * 250.0,
            "{}",
            shape_error(&markers)
        );
        assert!(joints[joint::LEFT_HAND].distance(hand) < 1.0);
        // The shoulder comes part of the way with the elbow (the field on the joints'
        // distances in the model's pose, 150 mm apart): closer than 20 of the 30 mm.
        let e = joints[joint::LEFT_ARM].distance(shoulder);
        assert!(e < 20.0, "shoulder {e} mm off");
        assert!(joints[joint::RIGHT_FOOT].distance(Vec3::new(-2000.0, 0.0, 0.0)) < 1e-3);
    }

    #[test]
    fn a_limb_the_model_guesses_is_filtered_and_a_fitted_one_follows_its_fits() {
        // Forty frame sets of a body walking 10 mm a set along x, its left forearm turning
        // 0.02 rad a set and seen by two cameras (fitted); the model's right ankle jumps
        // 40 mm about its true place from set to set (no camera sees that leg). The rig is
        // the two cameras that see the forearm (no camera is lost).
        let mut two = centres();
        two[2] = None;
        two[3] = None;
        let run = |config: RefineConfig| {
            let mut r = Refiner::new(config);
            let mut errors = ([0.0f32; 40], [0.0f32; 40]);
            for t in 0..40 {
                let pose = Similarity {
                    rotation: glam::Quat::from_axis_angle(Vec3::Y, 0.4 + 0.02 * t as f32),
                    scale: 1.0,
                    translation: Vec3::new(200.0 + 10.0 * t as f32, 900.0, 100.0),
                };
                let truth: [Vec3; MARKER_COUNT] =
                    core::array::from_fn(|i| pose.apply(Vec3::from(MARKER_TEMPLATE_MM[i])));
                let mut markers = truth;
                let mut cloud: HVec<CloudPoint, 16> = HVec::new();
                for (n, i) in segment_members(joint::LEFT_FORE_ARM).take(4).enumerate() {
                    let _ = cloud.push(seen(0, truth[i], 10.0 - n as f32));
                    let _ = cloud.push(seen(1, truth[i], n as f32 - 5.0));
                }
                let hand = SEGMENT_JOINTS
                    .iter()
                    .find(|sj| {
                        sj.segment as usize == joint::LEFT_FORE_ARM
                            && sj.joint as usize == joint::LEFT_HAND
                    })
                    .map(|sj| pose.apply(Vec3::from(sj.template_mm)))
                    .unwrap();
                let walk = Vec3::new(10.0 * t as f32, 0.0, 0.0);
                let mut joints = [Vec3::new(0.0, 900.0, 0.0) + walk; JOINT_COUNT];
                joints[joint::LEFT_ARM] = pose.translation + Vec3::new(0.0, 450.0, 0.0);
                joints[joint::LEFT_HAND] = hand + Vec3::new(0.0, 0.0, 30.0);
                let hip = Vec3::new(-1500.0, 900.0, 0.0) + walk;
                let ankle = hip + Vec3::new(0.0, -800.0, 0.0);
                let jump = if t % 2 == 0 { 40.0 } else { -40.0 };
                joints[joint::RIGHT_UP_LEG] = hip;
                joints[joint::RIGHT_FOOT] = ankle + Vec3::new(jump, 0.0, 0.0);
                let s = r.refine(&cloud, &two, &mut markers, &mut joints, t > 0);
                assert!(!s.camera_lost());
                errors.0[t] = joints[joint::RIGHT_FOOT].distance(ankle);
                errors.1[t] = joints[joint::LEFT_HAND].distance(hand);
            }
            errors
        };
        // The model's places unfiltered (step 0), so that only the limb filter acts.
        let unsmoothed = RefineConfig {
            model_filter_alpha: 1.0,
            ..RefineConfig::default()
        };
        let (ankle, hand) = run(unsmoothed);
        // The first set takes the model's place; the filter then averages the jumps away.
        assert!((ankle[0] - 40.0).abs() < 1e-3, "{}", ankle[0]);
        let late = ankle[20..].iter().sum::<f32>() / 20.0;
        assert!(
            late < 20.0,
            "the guessed ankle is {late} mm off (the model's: 40)"
        );
        // The fitted hand follows its fits as the forearm turns: it does not lag behind.
        let worst = hand.iter().fold(0.0f32, |a, b| a.max(*b));
        assert!(worst < 3.0, "the fitted hand is up to {worst} mm off");
        // Off: the model's ankle as it came.
        let (ankle, hand_off) = run(RefineConfig {
            limb_filter_process_mm: 0.0,
            ..unsmoothed
        });
        assert!(ankle.iter().all(|e| (e - 40.0).abs() < 1e-3), "{ankle:?}");
        assert!(hand_off.iter().all(|e| *e < 1.0), "{hand_off:?}");
    }

    #[test]
    fn the_models_jitter_is_smoothed_a_steady_walk_followed_and_a_jump_taken_at_once() {
        // No camera sees anything: the places that come out are step 0's alone. A body
        // walks 10 mm a set along x; the model puts its markers and joints 30 mm either
        // side of their true places, one way then the other (the left hand's joint is not
        // known in set 25).
        let run = |config: RefineConfig, jitter_mm: f32, follows: &dyn Fn(usize) -> bool| {
            let mut r = Refiner::new(config);
            let mut errors = [[0.0f32; 2]; 40];
            for (t, error) in errors.iter_mut().enumerate() {
                let walk = Vec3::new(10.0 * t as f32, 0.0, 0.0);
                let truth: [Vec3; MARKER_COUNT] = core::array::from_fn(|i| {
                    Vec3::from(MARKER_TEMPLATE_MM[i]) + Vec3::new(0.0, 900.0, 0.0) + walk
                });
                let off = Vec3::new(if t % 2 == 0 { jitter_mm } else { -jitter_mm }, 0.0, 0.0);
                let mut markers = truth.map(|m| m + off);
                let mut joints = [Vec3::new(0.0, 900.0, 0.0) + walk + off; JOINT_COUNT];
                if t == 25 {
                    joints[joint::LEFT_HAND] = Vec3::NAN;
                }
                let s = r.refine(&[], &centres(), &mut markers, &mut joints, follows(t));
                assert_eq!(s.labelled, 0);
                if t == 25 {
                    assert!(joints[joint::LEFT_HAND].is_nan());
                }
                let worst = markers
                    .iter()
                    .zip(truth)
                    .map(|(m, t)| m.distance(t))
                    .fold(0.0f32, f32::max);
                *error = [
                    worst,
                    joints[joint::HIPS].distance(Vec3::new(0.0, 900.0, 0.0) + walk),
                ];
            }
            errors
        };
        let always = |t: usize| t > 0;
        // Steady: after the first sets the walk is followed with no lag.
        let steady = run(RefineConfig::default(), 0.0, &always);
        assert!(steady[0] == [0.0, 0.0], "{:?}", steady[0]);
        assert!(
            steady[1][0] > 1.0,
            "the filter starts at rest: {:?}",
            steady[1]
        );
        for e in &steady[10..] {
            assert!(e[0] < 0.1 && e[1] < 0.1, "{steady:?}");
        }
        // Jitter: about halved once the filter has settled (the model's: 30 mm).
        let smoothed = run(RefineConfig::default(), 30.0, &always);
        for e in &smoothed[20..] {
            assert!(e[0] < 16.0 && e[1] < 16.0, "{smoothed:?}");
        }
        // Off, or a set that does not follow the last: the model's places as they came.
        let off = run(
            RefineConfig {
                model_filter_alpha: 1.0,
                ..RefineConfig::default()
            },
            30.0,
            &always,
        );
        assert!(off.iter().all(|e| (e[0] - 30.0).abs() < 1e-3), "{off:?}");
        let broken = run(RefineConfig::default(), 30.0, &|t| t > 0 && t != 30);
        assert!((broken[30][0] - 30.0).abs() < 1e-3, "{:?}", broken[30]);
        assert!(broken[31][0] < 29.0, "{:?}", broken[31]);
        // A jump past `model_filter_reset_mm` is taken at once: the same jitter with a
        // 20 mm reset leaves every place where the model put it.
        let reset = run(
            RefineConfig {
                model_filter_reset_mm: 20.0,
                ..RefineConfig::default()
            },
            30.0,
            &always,
        );
        assert!(
            reset.iter().all(|e| (e[0] - 30.0).abs() < 1e-3),
            "{reset:?}"
        );
    }

    /// Places of one keypoint `places_mm[t]` (x, mm) through step 0 alone (no camera sees
    /// anything) at `rate_hz` (None: the refiner left at the reference rate, so the gains
    /// chosen per 30 Hz frame set act per set at any rate); what came out, in `out`.
    fn model_filtered(rate_hz: Option<f32>, places_mm: &[f32], out: &mut [f32]) {
        let mut r = Refiner::new(RefineConfig::default());
        if let Some(hz) = rate_hz {
            assert_eq!(r.set_frame_rate_hz(hz), Ok(()));
        }
        for (t, (x, o)) in places_mm.iter().zip(out.iter_mut()).enumerate() {
            let off = Vec3::new(*x, 900.0, 0.0);
            let mut markers: [Vec3; MARKER_COUNT] =
                core::array::from_fn(|i| Vec3::from(MARKER_TEMPLATE_MM[i]) + off);
            let mut joints = [off; JOINT_COUNT];
            r.refine(&[], &centres(), &mut markers, &mut joints, t > 0);
            *o = markers[0].x - MARKER_TEMPLATE_MM[0][0];
        }
    }

    /// Deterministic noise, uniform in [-1, 1).
    fn noise(state: &mut u64) -> f32 {
        *state ^= *state << 13;
        *state ^= *state >> 7;
        *state ^= *state << 17;
        (*state >> 40) as f32 / (1u64 << 23) as f32 - 1.0
    }

    #[test]
    fn the_settings_counted_in_frame_sets_keep_their_seconds_at_another_rig_rate() {
        let cfg = RefineConfig::default();
        // At the reference rate: the configured values, bit for bit.
        let same = cfg.at_rate(REFERENCE_RATE_HZ);
        assert_eq!(
            same,
            RatedSettings {
                model_filter_alpha: cfg.model_filter_alpha,
                model_filter_beta: cfg.model_filter_beta,
                limb_filter_process_mm: cfg.limb_filter_process_mm,
                limb_velocity_prior_mm2: LIMB_VELOCITY_PRIOR_MM2,
                camera_lost_sets: cfg.camera_lost_sets,
            }
        );
        assert_eq!(Refiner::new(cfg).rated(), same);
        // At 90 Hz: three times the sets before a camera is lost, a ninth of the limb's
        // random change per set, and step 0's gains whose error moves in three sets as the
        // reference rate's does in one (the same two poles).
        let fast = cfg.at_rate(90.0);
        assert_eq!(fast.camera_lost_sets, 3 * cfg.camera_lost_sets);
        assert!((fast.limb_filter_process_mm * 9.0 - cfg.limb_filter_process_mm).abs() < 1e-5);
        assert!((fast.limb_velocity_prior_mm2 * 9.0 - LIMB_VELOCITY_PRIOR_MM2).abs() < 1e-2);
        let error_move = |a: f32, b: f32| {
            let (a, b) = (f64::from(a), f64::from(b));
            [[1.0 - a, 1.0 - a], [-b, 1.0 - b]]
        };
        let mul = |x: [[f64; 2]; 2], y: [[f64; 2]; 2]| {
            core::array::from_fn::<_, 2, _>(|i| {
                core::array::from_fn::<_, 2, _>(|j| x[i][0] * y[0][j] + x[i][1] * y[1][j])
            })
        };
        let m = error_move(fast.model_filter_alpha, fast.model_filter_beta);
        let three = mul(mul(m, m), m);
        let one = error_move(cfg.model_filter_alpha, cfg.model_filter_beta);
        let trace_det =
            |m: [[f64; 2]; 2]| (m[0][0] + m[1][1], m[0][0] * m[1][1] - m[0][1] * m[1][0]);
        let (t3, d3) = trace_det(three);
        let (t1, d1) = trace_det(one);
        assert!(
            (t3 - t1).abs() < 1e-5 && (d3 - d1).abs() < 1e-5,
            "{three:?} {one:?}"
        );
        assert!(fast.model_filter_alpha < cfg.model_filter_alpha);
        // There and back, for complex poles (0.7, 0.3), real ones and negative ones.
        for (a, b) in [(0.7f32, 0.3f32), (0.5, 0.05), (0.2, 0.01), (0.95, 1.5)] {
            for k in [1.0f32 / 3.0, 0.25, 0.5, 2.0] {
                let (a2, b2) = alpha_beta_at(a, b, k);
                assert!(
                    a2 > 0.0 && a2 < 1.0 && b2 >= 0.0 && b2 < 4.0 - 2.0 * a2,
                    "{a2} {b2}"
                );
                let (a3, b3) = alpha_beta_at(a2, b2, 1.0 / k);
                assert!(
                    (a3 - a).abs() < 1e-4 && (b3 - b).abs() < 1e-4,
                    "{a} {b} {k}: {a3} {b3}"
                );
            }
        }
        // Off stays off.
        assert_eq!(alpha_beta_at(1.0, 0.3, 1.0 / 3.0), (1.0, 0.3));
        assert_eq!(
            RefineConfig {
                camera_lost_sets: 0,
                ..cfg
            }
            .at_rate(90.0)
            .camera_lost_sets,
            0
        );
        assert_eq!(
            RefineConfig {
                camera_lost_sets: 1,
                ..cfg
            }
            .at_rate(15.0)
            .camera_lost_sets,
            1
        );
    }

    #[test]
    fn at_90_hz_step_0_settles_as_fast_in_seconds_and_smooths_more_of_the_models_noise() {
        // A jump of 100 mm 0.5 s in (it settles, within 3 mm for good, in about 0.2 s at
        // 30 Hz), then 2 s of the model's noise of up to 50 mm either way about a still place.
        let settle_secs = |rate_hz: Option<f32>, hz: f32| {
            let mut places = [0.0f32; 180];
            let jump = (hz / 2.0) as usize;
            let sets = (hz * 1.5) as usize;
            for p in &mut places[jump..sets] {
                *p = 100.0;
            }
            let mut out = [0.0f32; 180];
            model_filtered(rate_hz, &places[..sets], &mut out[..sets]);
            let last_off = (jump..sets).rev().find(|&t| (out[t] - 100.0).abs() > 3.0);
            last_off.map_or(0.0, |t| (t + 1 - jump) as f32 / hz)
        };
        let at_30 = settle_secs(None, 30.0);
        let at_90 = settle_secs(Some(90.0), 90.0);
        let per_set_90 = settle_secs(None, 90.0);
        assert!((0.1..0.4).contains(&at_30), "{at_30} s");
        assert!(
            (at_90 - at_30).abs() < 0.35 * at_30,
            "{at_90} s at 90 Hz, {at_30} at 30"
        );
        // The gains per set at 90 Hz settle in a third of the time: they smooth less.
        assert!(per_set_90 < 0.5 * at_30, "{per_set_90} s");
        let rms = |rate_hz: Option<f32>, hz: f32| {
            let sets = (hz * 2.0) as usize;
            let mut state = 0x9e37_79b9_7f4a_7c15u64;
            let mut places = [0.0f32; 180];
            for p in &mut places[..sets] {
                *p = 50.0 * noise(&mut state);
            }
            let mut out = [0.0f32; 180];
            model_filtered(rate_hz, &places[..sets], &mut out[..sets]);
            let settled = &out[sets / 4..sets];
            sqrt(settled.iter().map(|e| e * e).sum::<f32>() / settled.len() as f32)
        };
        let (noise_30, noise_90, noise_per_set_90) =
            (rms(None, 30.0), rms(Some(90.0), 90.0), rms(None, 90.0));
        // The model's noise: 50 / sqrt(3) = 28.9 mm RMS.
        assert!(noise_30 < 26.0, "{noise_30}");
        assert!(
            noise_90 < 0.8 * noise_per_set_90,
            "{noise_90} {noise_per_set_90}"
        );
        assert!(noise_90 < 0.8 * noise_30, "{noise_90} {noise_30}");
    }

    #[test]
    fn at_90_hz_the_limb_filter_smooths_more_and_a_camera_is_lost_after_as_many_seconds() {
        // An unfitted ankle guessed 30 mm either way (uniform noise) about a still place, for
        // 2 s: the limb filter's random change is the same acceleration at 90 Hz.
        let rms = |rate_hz: f32, sets: usize| {
            let mut r = Refiner::new(RefineConfig {
                limb_filter_marker_weight: 0.0,
                limb_filter_unfitted_sigma_mm: 30.0,
                ..RefineConfig::default()
            });
            assert_eq!(r.set_frame_rate_hz(rate_hz), Ok(()));
            let none = [None; JOINT_COUNT];
            let mut joints = [Vec3::new(0.0, 900.0, 0.0); JOINT_COUNT];
            let still = Vec3::new(0.0, 100.0, 0.0);
            let mut state = 0x2545_f491_4f6c_dd1du64;
            let mut sum = 0.0;
            let rated = r.rated();
            for t in 0..sets {
                joints[joint::RIGHT_FOOT] = still + Vec3::new(30.0 * noise(&mut state), 0.0, 0.0);
                r.filter_limbs(&mut joints, &none, &rated);
                if t >= sets / 4 {
                    sum += joints[joint::RIGHT_FOOT].distance_squared(still);
                }
            }
            sqrt(sum / (sets - sets / 4) as f32)
        };
        let (at_30, at_90) = (rms(30.0, 60), rms(90.0, 180));
        assert!(at_90 < 0.8 * at_30, "{at_90} mm at 90 Hz, {at_30} at 30");
        // Camera 3 silent: lost after 10 sets at 30 Hz, after 30 at 90 Hz (a third of a
        // second both).
        let lost_after = |rate_hz: f32| {
            let mut r = Refiner::new(RefineConfig::default());
            assert_eq!(r.set_frame_rate_hz(rate_hz), Ok(()));
            let cloud = [
                seen(0, Vec3::new(0.0, 1000.0, 200.0), 0.0),
                seen(1, Vec3::new(-600.0, 1000.0, 0.0), 0.0),
                seen(2, Vec3::new(0.0, 1000.0, 800.0), 0.0),
            ];
            (1..200).find(|_| {
                let mut markers = [Vec3::new(0.0, 1000.0, 0.0); MARKER_COUNT];
                let mut joints = [Vec3::new(0.0, 1000.0, 0.0); JOINT_COUNT];
                r.refine(&cloud, &centres(), &mut markers, &mut joints, true)
                    .camera_lost()
            })
        };
        assert_eq!(lost_after(30.0), Some(10));
        assert_eq!(lost_after(90.0), Some(30));
    }

    #[test]
    fn a_rig_rate_the_refinement_cannot_count_sets_at_is_refused_and_changes_nothing() {
        let mut r = Refiner::new(RefineConfig::default());
        assert_eq!(r.set_frame_rate_hz(90.0), Ok(()));
        for hz in [0.0, -30.0, f32::NAN, f32::INFINITY, 1000.5] {
            let e = r.set_frame_rate_hz(hz);
            assert!(
                matches!(e, Err(RefineConfigError::FrameRate(_))),
                "{hz}: {e:?}"
            );
            assert_eq!(r.frame_rate_hz(), 90.0);
        }
        let message = std::format!("{}", RefineConfigError::FrameRate(0.0));
        assert!(message.contains("frame rate 0 Hz"), "{message}");
    }

    #[test]
    fn a_limb_move_the_prediction_cannot_explain_is_taken_at_once() {
        // An ankle 800 mm below its hip for 30 sets, then kicked 200 mm out on every axis
        // and held there; every place a guess of 30 mm.
        let after_kick = |gate: f32| {
            let mut r = Refiner::new(RefineConfig {
                limb_filter_marker_weight: 0.0,
                limb_filter_unfitted_sigma_mm: 30.0,
                limb_filter_maneuver_gate: gate,
                ..RefineConfig::default()
            });
            let none = [None; JOINT_COUNT];
            let mut joints = [Vec3::new(0.0, 900.0, 0.0); JOINT_COUNT];
            let still = Vec3::new(0.0, 100.0, 0.0);
            let kicked = still + Vec3::splat(200.0);
            let mut errors = [0.0f32; 3];
            let rated = r.rated();
            for t in 0..33 {
                let truth = if t < 30 { still } else { kicked };
                joints[joint::RIGHT_FOOT] = truth;
                r.filter_limbs(&mut joints, &none, &rated);
                if t < 30 {
                    assert!(joints[joint::RIGHT_FOOT].distance(truth) < 1e-2);
                } else {
                    errors[t - 30] = joints[joint::RIGHT_FOOT].distance(truth);
                }
            }
            errors
        };
        let gated = after_kick(2.5);
        let lagging = after_kick(0.0);
        assert!(gated[0] < 20.0, "{gated:?}");
        assert!(lagging[0] > 100.0, "{lagging:?} (the kick is 346 mm)");
        assert!(gated.iter().all(|e| *e < 20.0), "{gated:?}");
    }

    #[test]
    fn a_limb_guess_near_labelled_markers_is_trusted_more_and_a_fitted_one_most() {
        let mut r = Refiner::new(RefineConfig::default());
        let none = [None; JOINT_COUNT];
        let cfg = r.config;
        // Nothing labelled: a guess is the model's alone.
        assert_eq!(
            r.limb_sigma_mm(joint::LEFT_HAND, &none),
            cfg.limb_filter_unfitted_sigma_mm
        );
        // The left forearm's markers labelled: the left hand's guess moved with them, the
        // right ankle's (far on the body) not.
        for i in segment_members(joint::LEFT_FORE_ARM) {
            r.label[i] = Some(0);
        }
        let hand = r.limb_sigma_mm(joint::LEFT_HAND, &none);
        let ankle = r.limb_sigma_mm(joint::RIGHT_FOOT, &none);
        assert!(hand < 0.3 * cfg.limb_filter_unfitted_sigma_mm, "{hand}");
        assert!(
            (ankle - cfg.limb_filter_unfitted_sigma_mm).abs() < 0.01,
            "{ankle}"
        );
        // The forearm fitted: the hand is the fit's, its spread on the segment with it.
        let mut fitted = none;
        fitted[joint::LEFT_FORE_ARM] = Some(Similarity {
            rotation: glam::Quat::IDENTITY,
            scale: 1.0,
            translation: Vec3::ZERO,
        });
        let spread = SEGMENT_JOINTS
            .iter()
            .find(|sj| {
                sj.segment as usize == joint::LEFT_FORE_ARM && sj.joint as usize == joint::LEFT_HAND
            })
            .map(|sj| sj.spread_mm)
            .unwrap();
        let fit = r.limb_sigma_mm(joint::LEFT_HAND, &fitted);
        let want = (cfg.limb_filter_fitted_sigma_mm.powi(2) + spread * spread).sqrt();
        assert!((fit - want).abs() < 1e-4, "{fit} against {want}");
        // Off: every guess alike.
        r.config.limb_filter_marker_weight = 0.0;
        assert_eq!(
            r.limb_sigma_mm(joint::LEFT_HAND, &none),
            cfg.limb_filter_unfitted_sigma_mm
        );
    }

    #[test]
    fn one_measured_marker_and_two_single_camera_rays_fit_a_segment() {
        // The left foot where its template says; the model put it 25 mm off. Cameras 0 and 1
        // saw its first marker, camera 0 alone its second and third (depths 4 mm off), no
        // camera its fourth.
        let pose = Similarity {
            rotation: glam::Quat::from_axis_angle(Vec3::Y, -0.7),
            scale: 1.0,
            translation: Vec3::new(-150.0, 100.0, 250.0),
        };
        let truth: [Vec3; MARKER_COUNT] =
            core::array::from_fn(|i| pose.apply(Vec3::from(MARKER_TEMPLATE_MM[i])));
        let foot: HVec<usize, 8> = segment_members(joint::LEFT_FOOT).collect();
        assert_eq!(foot.len(), 4);
        let mut cloud: HVec<CloudPoint, 8> = HVec::new();
        let _ = cloud.push(seen(0, truth[foot[0]], 12.0));
        let _ = cloud.push(seen(1, truth[foot[0]], -9.0));
        let _ = cloud.push(seen(0, truth[foot[1]], 4.0));
        let _ = cloud.push(seen(0, truth[foot[2]], -4.0));
        let offset = Vec3::new(25.0, 0.0, -10.0);
        let run = |config: RefineConfig| {
            let mut markers = truth.map(|m| m + offset);
            let mut joints = [Vec3::new(0.0, 900.0, 0.0); JOINT_COUNT];
            let mut r = Refiner::new(config);
            let s = r.refine(&cloud, &centres(), &mut markers, &mut joints, false);
            (s, markers, r)
        };
        let (s, markers, r) = run(RefineConfig::default());
        assert_eq!(
            (s.triangulated, s.labelled, s.segments_with_rays),
            (1, 1, 1),
            "{s:?}"
        );
        // The two ray markers lie on camera 0's rays (and say so on the wire), the fourth
        // where the fit puts it: all within a few mm, where the model was 27 mm off.
        let o = centres()[0].unwrap();
        for &i in &foot[1..3] {
            let u = (truth[i] - o).normalize();
            let rel = markers[i] - o;
            assert!(
                (rel - u * rel.dot(u)).length() < 0.1,
                "marker {i} off its ray"
            );
            assert_eq!(r.measured_by(i), Some(1));
        }
        for &i in foot.iter() {
            let e = markers[i].distance(truth[i]);
            assert!(e < 8.0, "marker {i}: {e} mm");
        }
        // Without the rays the segment keeps the model's place, less the field's move.
        let (s, markers, _) = run(RefineConfig {
            segment_ray_gate_mm: 0.0,
            ..RefineConfig::default()
        });
        assert_eq!(s.segments_with_rays, 0);
        assert!(markers[foot[3]].distance(truth[foot[3]]) > 8.0);
    }

    #[test]
    fn a_segment_measured_in_two_markers_turns_about_them_onto_single_camera_rays() {
        // The left forearm where its template says. Cameras 0 and 1 saw two of its markers,
        // camera 0 alone its other five (depths 30 mm off); the model turned it 90 degrees
        // about the line through the two.
        let pose = Similarity {
            rotation: glam::Quat::from_axis_angle(Vec3::new(0.3, 1.0, 0.2).normalize(), 0.9),
            scale: 1.0,
            translation: Vec3::new(100.0, 1100.0, 200.0),
        };
        let truth: [Vec3; MARKER_COUNT] =
            core::array::from_fn(|i| pose.apply(Vec3::from(MARKER_TEMPLATE_MM[i])));
        let arm: HVec<usize, 8> = segment_members(joint::LEFT_FORE_ARM).collect();
        assert_eq!(arm.len(), 7);
        let (a, b) = (truth[arm[0]], truth[arm[1]]);
        let turn = glam::Quat::from_axis_angle((b - a).normalize(), 90f32.to_radians());
        let model: [Vec3; MARKER_COUNT] = core::array::from_fn(|i| a + turn * (truth[i] - a));
        let mut cloud: HVec<CloudPoint, 16> = HVec::new();
        for (camera, depth_error_mm) in [(0, 3.0), (1, -2.0)] {
            let _ = cloud.push(seen(camera, a, depth_error_mm));
            let _ = cloud.push(seen(camera, b, -depth_error_mm));
        }
        for (k, &i) in arm[2..].iter().enumerate() {
            let _ = cloud.push(seen(0, truth[i], if k % 2 == 0 { 30.0 } else { -30.0 }));
        }
        let run = |config: RefineConfig| {
            let mut markers = model;
            let mut joints = [Vec3::new(0.0, 900.0, 0.0); JOINT_COUNT];
            let mut r = Refiner::new(config);
            let s = r.refine(&cloud, &centres(), &mut markers, &mut joints, false);
            (s, markers)
        };
        let (s, markers) = run(RefineConfig::default());
        assert_eq!((s.triangulated, s.labelled), (2, 2), "{s:?}");
        assert_eq!(s.segments_with_rays, 1, "{s:?}");
        // All within 12 mm, where the model was up to 140 mm off: the turn's 3 degree steps
        // leave up to 1.5 degrees, and the ray markers keep the turn's places along their
        // rays (a 10 mm sigma against the depth's 90 mm).
        for &i in arm.iter() {
            let e = markers[i].distance(truth[i]);
            assert!(e < 12.0, "marker {i}: {e} mm");
        }
        // Without the turn the rays are looked for near the model's turned places.
        let (s, markers) = run(RefineConfig {
            segment_hinge_gate_mm: 0.0,
            ..RefineConfig::default()
        });
        let worst = arm
            .iter()
            .map(|&i| markers[i].distance(truth[i]))
            .fold(0.0f32, f32::max);
        assert_eq!(s.segments_with_rays, 0, "{s:?}");
        assert!(worst > 50.0, "{worst} mm");
    }

    #[test]
    fn three_measured_markers_the_model_mixed_up_are_relabelled_where_rays_confirm_the_shape() {
        // The left forearm where its template says: cameras 0 and 1 saw three of its
        // markers, camera 0 alone three others. The model swapped two of the measured ones
        // (93 mm apart) and put the rest 40 mm off.
        let pose = Similarity {
            rotation: glam::Quat::from_axis_angle(Vec3::new(0.3, 1.0, 0.2).normalize(), 0.9),
            scale: 1.0,
            translation: Vec3::new(100.0, 1100.0, 200.0),
        };
        let truth: [Vec3; MARKER_COUNT] =
            core::array::from_fn(|i| pose.apply(Vec3::from(MARKER_TEMPLATE_MM[i])));
        let arm: HVec<usize, 8> = segment_members(joint::LEFT_FORE_ARM).collect();
        let (measured, seen_once) = (&arm[..3], &arm[3..6]);
        let mut cloud: HVec<CloudPoint, 16> = HVec::new();
        for &i in measured {
            let _ = cloud.push(seen(0, truth[i], 3.0));
            let _ = cloud.push(seen(1, truth[i], -3.0));
        }
        for &i in seen_once {
            let _ = cloud.push(seen(0, truth[i], 20.0));
        }
        let mut model = truth.map(|m| m + Vec3::new(40.0, 0.0, 0.0));
        let (a, b) = (measured[0], measured[2]);
        model[a] = truth[b] + Vec3::new(2.0, 0.0, 0.0);
        model[b] = truth[a] + Vec3::new(2.0, 0.0, 0.0);
        let run = |config: RefineConfig| {
            let mut markers = model;
            let mut joints = [Vec3::new(0.0, 900.0, 0.0); JOINT_COUNT];
            let mut r = Refiner::new(config);
            let s = r.refine(&cloud, &centres(), &mut markers, &mut joints, false);
            let worst = arm
                .iter()
                .map(|&i| markers[i].distance(truth[i]))
                .fold(0.0f32, f32::max);
            (s, worst)
        };
        let (s, worst) = run(RefineConfig::default());
        assert_eq!((s.triangulated, s.segments_matched), (3, 1), "{s:?}");
        assert!(worst < 12.0, "{worst} mm, {s:?}");
        // A match of three markers alone does not relabel them.
        let (s, worst) = run(RefineConfig {
            segment_match_ray_min: 0,
            ..RefineConfig::default()
        });
        assert_eq!(s.segments_matched, 0, "{s:?}");
        assert!(worst > 30.0, "{worst} mm, {s:?}");
    }

    #[test]
    fn a_second_pass_labels_a_marker_the_model_put_beyond_the_label_gate() {
        // Five of the left forearm's markers measured; the model put four of them 30 mm off
        // and the fifth 200 mm off (past the 120 mm label gate). The shape match is off, so
        // only the fit of the four, then a second labelling near the fitted places, finds
        // the fifth its point.
        let pose = Similarity {
            rotation: glam::Quat::from_axis_angle(Vec3::new(1.0, 0.2, 0.0).normalize(), 0.6),
            scale: 1.0,
            translation: Vec3::new(-300.0, 1100.0, 0.0),
        };
        // The other segments' markers far away (their templates share the arm's origin).
        let truth: [Vec3; MARKER_COUNT] = core::array::from_fn(|i| {
            let far = if MARKER_SEGMENT[i] as usize == joint::LEFT_FORE_ARM {
                Vec3::ZERO
            } else {
                Vec3::new(0.0, 0.0, 3000.0)
            };
            pose.apply(Vec3::from(MARKER_TEMPLATE_MM[i])) + far
        });
        let arm: HVec<usize, 8> = segment_members(joint::LEFT_FORE_ARM).collect();
        let mut cloud: HVec<CloudPoint, 16> = HVec::new();
        for (n, &i) in arm.iter().take(5).enumerate() {
            let _ = cloud.push(seen(0, truth[i], 6.0 - n as f32));
            let _ = cloud.push(seen(1, truth[i], n as f32 - 4.0));
        }
        let fifth = arm[4];
        let run = |passes: u8| {
            let mut markers = truth.map(|m| m + Vec3::new(0.0, 30.0, 0.0));
            markers[fifth] = truth[fifth] + Vec3::new(0.0, 0.0, 200.0);
            let mut joints = [Vec3::new(0.0, 900.0, 0.0); JOINT_COUNT];
            let mut r = Refiner::new(RefineConfig {
                segment_match_min: 0,
                segment_passes: passes,
                ..RefineConfig::default()
            });
            let s = r.refine(&cloud, &centres(), &mut markers, &mut joints, false);
            (s, markers[fifth], r.label_of(fifth).is_some())
        };
        let (s, at, labelled) = run(2);
        assert_eq!((s.triangulated, s.labelled), (5, 5), "{s:?}");
        assert!(labelled && at.distance(truth[fifth]) < 0.5);
        let (s, _, labelled) = run(1);
        assert_eq!(s.labelled, 4, "{s:?}");
        assert!(!labelled);
    }

    #[test]
    fn a_segment_fitted_in_the_last_set_keeps_its_turn_where_one_marker_is_measured() {
        let segment_truth = |pose: &Similarity| -> [Vec3; MARKER_COUNT] {
            core::array::from_fn(|i| {
                let far = if MARKER_SEGMENT[i] as usize == joint::LEFT_FORE_ARM {
                    Vec3::ZERO
                } else {
                    Vec3::new(0.0, 0.0, 3000.0)
                };
                pose.apply(Vec3::from(MARKER_TEMPLATE_MM[i])) + far
            })
        };
        let first = Similarity {
            rotation: glam::Quat::from_axis_angle(Vec3::Z, 0.5),
            scale: 1.0,
            translation: Vec3::new(100.0, 1200.0, 0.0),
        };
        // The next set: the forearm moved 20 mm, not turned.
        let second = Similarity {
            translation: first.translation + Vec3::new(20.0, 0.0, 0.0),
            ..first
        };
        let (a, b) = (segment_truth(&first), segment_truth(&second));
        let arm: HVec<usize, 8> = segment_members(joint::LEFT_FORE_ARM).collect();
        let mut cloud_a: HVec<CloudPoint, 16> = HVec::new();
        for (n, &i) in arm.iter().take(4).enumerate() {
            let _ = cloud_a.push(seen(0, a[i], 5.0 - n as f32));
            let _ = cloud_a.push(seen(1, a[i], n as f32 - 3.0));
        }
        // In the second set only the first marker is measured, and the model turned the
        // forearm 0.4 rad about it.
        let mut cloud_b: HVec<CloudPoint, 4> = HVec::new();
        let _ = cloud_b.push(seen(0, b[arm[0]], 4.0));
        let _ = cloud_b.push(seen(1, b[arm[0]], -2.0));
        let turn = glam::Quat::from_axis_angle(Vec3::Y, 0.4);
        let model_b: [Vec3; MARKER_COUNT] =
            core::array::from_fn(|i| b[arm[0]] + turn * (b[i] - b[arm[0]]));
        let worst_unmeasured = |hold: bool| {
            let mut r = Refiner::new(RefineConfig {
                segment_hold: hold,
                ..RefineConfig::default()
            });
            let mut joints = [Vec3::new(0.0, 900.0, 0.0); JOINT_COUNT];
            let mut markers = a.map(|m| m + Vec3::new(0.0, 20.0, 0.0));
            let s = r.refine(&cloud_a, &centres(), &mut markers, &mut joints, false);
            assert_eq!(s.segments, 1, "{s:?}");
            let mut markers = model_b;
            let s = r.refine(&cloud_b, &centres(), &mut markers, &mut joints, true);
            assert_eq!((s.labelled, s.segments), (1, 0), "{s:?}");
            arm[1..]
                .iter()
                .map(|&i| markers[i].distance(b[i]))
                .fold(0.0f32, f32::max)
        };
        let held = worst_unmeasured(true);
        assert!(held < 1.0, "{held} mm");
        // Without it the model's turned shape stands.
        assert!(worst_unmeasured(false) > 10.0);
    }

    #[test]
    fn without_triangulated_points_nothing_moves() {
        let mut markers = [Vec3::new(1.0, 2.0, 3.0); MARKER_COUNT];
        let mut joints = [Vec3::new(4.0, 5.0, 6.0); JOINT_COUNT];
        let (m0, j0) = (markers, joints);
        let cloud = [seen(0, Vec3::new(0.0, 1000.0, 0.0), 0.0)];
        let mut r = Refiner::new(RefineConfig::default());
        let s = r.refine(&cloud, &centres(), &mut markers, &mut joints, false);
        assert_eq!((s.triangulated, s.labelled), (0, 0));
        assert_eq!((markers, joints), (m0, j0));
    }

    #[test]
    fn a_camera_in_front_of_the_body_is_in_the_middle_bin_and_one_behind_on_the_seam() {
        let forward = Vec3::new(0.0, 0.0, 1.0);
        let hips = Vec3::new(0.0, 950.0, 0.0);
        let c = centres();
        let bins: [Option<usize>; 4] =
            core::array::from_fn(|k| c[k].and_then(|centre| yaw_bin(forward, hips, centre)));
        // Camera 0 straight ahead, 1 to the left (counter-clockwise from above), 3 to the
        // right, 2 right behind: on the +-180 degree seam, the first bin or the last.
        assert_eq!([bins[0], bins[1], bins[3]], [Some(6), Some(9), Some(3)]);
        assert!(matches!(bins[2], Some(0) | Some(11)), "{bins:?}");
        // Left up leg at +x, right at -x: facing +z.
        let mut joints = [hips; JOINT_COUNT];
        joints[joint::LEFT_UP_LEG].x = 100.0;
        joints[joint::RIGHT_UP_LEG].x = -100.0;
        assert!(body_forward(&joints).normalize().distance(forward) < 1e-6);
        // No direction, no bin.
        assert_eq!(yaw_bin(Vec3::ZERO, hips, Vec3::new(0.0, 0.0, 2000.0)), None);
    }

    #[test]
    fn a_front_marker_takes_the_point_the_cameras_in_front_saw_though_one_from_behind_is_nearer() {
        let strn = crate::body::marker_index("STRN").unwrap_or(0);
        // The body faces halfway between cameras 0 and 1, so they see its chest; 2 and 3
        // are behind it.
        let mut joints = [Vec3::new(0.0, 950.0, 0.0); JOINT_COUNT];
        let left = Vec3::new(1.0, 0.0, -1.0).normalize() * 100.0;
        joints[joint::LEFT_UP_LEG] += left;
        joints[joint::RIGHT_UP_LEG] -= left;
        let predicted = Vec3::new(0.0, 1350.0, 0.0);
        let front = predicted + Vec3::new(30.0, 0.0, 0.0);
        let back = predicted + Vec3::new(0.0, 0.0, -25.0);
        let cloud = [
            seen(0, front, 0.0),
            seen(1, front, 0.0),
            seen(2, back, 0.0),
            seen(3, back, 0.0),
        ];
        let run = |weight: f32| {
            let mut markers = [Vec3::new(0.0, 5000.0, 0.0); MARKER_COUNT];
            markers[strn] = predicted;
            let mut j = joints;
            let mut r = Refiner::new(RefineConfig {
                visibility_weight_mm: weight,
                rounds: 1,
                ..RefineConfig::default()
            });
            let s = r.refine(&cloud, &centres(), &mut markers, &mut j, false);
            assert_eq!((s.triangulated, s.labelled), (2, 1));
            markers[strn]
        };
        assert!(
            run(0.0).distance(back) < 0.01,
            "nearest first without the prior"
        );
        assert!(
            run(20.0).distance(front) < 0.01,
            "the prior picks the cameras in front"
        );
    }

    #[test]
    fn a_tracked_marker_keeps_its_point_where_the_model_would_have_given_it_away() {
        let a = Vec3::new(0.0, 1000.0, 0.0);
        let b = Vec3::new(90.0, 1000.0, 0.0);
        let cloud = [
            seen(0, a, 20.0),
            seen(1, a, -30.0),
            seen(0, b, 10.0),
            seen(1, b, 15.0),
        ];
        let mut joints = [Vec3::new(0.0, 950.0, 0.0); JOINT_COUNT];
        // Frame 1: the model puts markers 0 and 1 near their points.
        let frame1 = |m: &mut [Vec3; MARKER_COUNT]| {
            *m = [Vec3::new(0.0, 5000.0, 0.0); MARKER_COUNT];
            m[0] = a + Vec3::new(10.0, 0.0, 0.0);
            m[1] = b + Vec3::new(-10.0, 0.0, 0.0);
        };
        // Frame 2: the model swaps them, nearly: marker 0 lands next to b, marker 1 next to a.
        let frame2 = |m: &mut [Vec3; MARKER_COUNT]| {
            *m = [Vec3::new(0.0, 5000.0, 0.0); MARKER_COUNT];
            m[0] = b - Vec3::new(5.0, 0.0, 0.0);
            m[1] = a + Vec3::new(5.0, 0.0, 0.0);
        };
        let mut r = Refiner::new(RefineConfig::default());
        let mut m = [Vec3::ZERO; MARKER_COUNT];
        frame1(&mut m);
        let s = r.refine(&cloud, &centres(), &mut m, &mut joints, false);
        assert_eq!((s.labelled, s.tracked), (2, 0));
        assert!(m[0].distance(a) < 0.01 && m[1].distance(b) < 0.01);
        // The next frame set: the tracks hold the labels against the model's swap.
        frame2(&mut m);
        let s = r.refine(&cloud, &centres(), &mut m, &mut joints, true);
        assert_eq!((s.labelled, s.tracked), (2, 2));
        assert!(m[0].distance(a) < 0.01 && m[1].distance(b) < 0.01);
        // Not following (a dropped set): the model's labels are taken, swapped.
        frame2(&mut m);
        let s = r.refine(&cloud, &centres(), &mut m, &mut joints, false);
        assert_eq!((s.labelled, s.tracked), (2, 0));
        assert!(m[0].distance(b) < 0.01 && m[1].distance(a) < 0.01);
    }

    #[test]
    fn a_tracked_marker_one_camera_sees_is_placed_on_its_ray() {
        let a = Vec3::new(0.0, 1000.0, 0.0);
        let mut joints = [Vec3::new(0.0, 950.0, 0.0); JOINT_COUNT];
        let mut m = [Vec3::new(0.0, 5000.0, 0.0); MARKER_COUNT];
        m[0] = a + Vec3::new(30.0, 0.0, 0.0);
        let mut r = Refiner::new(RefineConfig::default());
        let both = [seen(0, a, 20.0), seen(1, a, -30.0)];
        let s = r.refine(&both, &centres(), &mut m, &mut joints, false);
        assert_eq!(s.labelled, 1);
        assert_eq!(r.measured_by(0), Some(0b11));
        // Next set: only camera 1 sees it, 60 mm too far along its ray; the model is 50 mm off.
        let one = [seen(1, a, 60.0)];
        m[0] = a + Vec3::new(0.0, 50.0, 0.0);
        let s = r.refine(&one, &centres(), &mut m, &mut joints, true);
        assert_eq!((s.labelled, s.ray_tracked), (0, 1));
        assert_eq!(r.measured_by(0), Some(0b10));
        // Across the ray exact, along it mostly the track's (sigma 10 mm against the depth's
        // 16.7 x 2.2^2 + 5 = 86 mm at this distance).
        assert!(m[0].distance(a) < 5.0, "{} mm", m[0].distance(a));
        // The segment fits take it as camera 1's ray, at the distance tracking put it, give or
        // take tracking's error (under `track_sigma_mm`, which weighed most).
        let Some(ray) = r.measured_ray(0, &m, &centres()) else {
            panic!("no ray for a ray-tracked marker");
        };
        assert_eq!(Some(ray.origin), centres()[1]);
        assert!((ray.origin + ray.direction * ray.distance_mm).distance(m[0]) < 1e-2);
        assert!((ray.direction.dot((a - ray.origin).normalize()) - 1.0).abs() < 1e-6);
        assert!(
            ray.sigma_mm < 10.0 && ray.sigma_mm > 9.0,
            "{}",
            ray.sigma_mm
        );
        assert_eq!(r.measured_ray(1, &m, &centres()), None);
        // Without the track the ray is not used, and the marker stays where the model put it.
        m[0] = a + Vec3::new(0.0, 50.0, 0.0);
        let s = r.refine(&one, &centres(), &mut m, &mut joints, false);
        assert_eq!(s.ray_tracked, 0);
        assert_eq!(r.measured_by(0), None);
        assert!(m[0].distance(a + Vec3::new(0.0, 50.0, 0.0)) < 1e-3);
    }

    /// Where the model put the hips' markers in the near-camera tests: 44 mm off.
    const HIPS_OFFSET: Vec3 = Vec3::new(30.0, -20.0, 25.0);

    /// The hips 1.1 m from camera 0 (the depth error there: 16.7 x 1.1^2 + 5 = 25 mm), with
    /// camera 0 alone seeing the first of their markers, each `depth_errors_mm` off along its
    /// ray: the true markers, the hips' members, the cloud.
    fn hips_near_camera_0(
        depth_errors_mm: &[f32],
    ) -> ([Vec3; MARKER_COUNT], HVec<usize, 8>, HVec<CloudPoint, 8>) {
        let pose = Similarity {
            rotation: glam::Quat::from_axis_angle(Vec3::Y, 0.4),
            scale: 1.0,
            translation: Vec3::new(50.0, 1050.0, 1150.0),
        };
        let truth: [Vec3; MARKER_COUNT] =
            core::array::from_fn(|i| pose.apply(Vec3::from(MARKER_TEMPLATE_MM[i])));
        let hips: HVec<usize, 8> = segment_members(joint::HIPS).collect();
        let mut cloud: HVec<CloudPoint, 8> = HVec::new();
        for (&i, e) in hips.iter().zip(depth_errors_mm) {
            let _ = cloud.push(seen(0, truth[i], *e));
        }
        (truth, hips, cloud)
    }

    /// One refinement of `cloud` where the model put the hips' markers `HIPS_OFFSET` off and
    /// every other marker far away (the other segments' templates overlap the hips').
    fn refine_hips(
        cloud: &[CloudPoint],
        truth: &[Vec3; MARKER_COUNT],
        config: RefineConfig,
    ) -> (RefineStats, [Vec3; MARKER_COUNT], Refiner) {
        let mut markers: [Vec3; MARKER_COUNT] = core::array::from_fn(|k| {
            if MARKER_SEGMENT[k] as usize == joint::HIPS {
                truth[k] + HIPS_OFFSET
            } else {
                Vec3::new(0.0, 5000.0, 0.0)
            }
        });
        let mut joints = [Vec3::new(0.0, 900.0, 0.0); JOINT_COUNT];
        let mut r = Refiner::new(config);
        let s = r.refine(cloud, &centres(), &mut markers, &mut joints, false);
        (s, markers, r)
    }

    #[test]
    fn a_segment_near_one_camera_is_measured_by_that_camera_alone() {
        // Camera 0 alone sees four of the hips' markers, their depths a few mm off.
        let (truth, hips, cloud) = hips_near_camera_0(&[3.0, -2.0, 4.0, -3.0]);
        assert!(hips.len() >= 5);
        let o = centres()[0].unwrap_or(Vec3::ZERO);
        assert!(hips.iter().all(|&i| truth[i].distance(o) < 1300.0));
        let (s, markers, r) = refine_hips(&cloud, &truth, RefineConfig::default());
        assert_eq!(
            (
                s.triangulated,
                s.single_camera,
                s.labelled,
                s.labelled_single_camera,
                s.segments
            ),
            (0, 4, 4, 4, 1),
            "{s:?}"
        );
        for &i in &hips[..4] {
            assert_eq!(r.measured_by(i), Some(1));
        }
        // Every marker of the segment, the unseen ones too, within a few mm.
        for &i in hips.iter() {
            let e = markers[i].distance(truth[i]);
            assert!(e < 8.0, "marker {i}: {e} mm");
        }
        // Without the near points nothing is measured and nothing moves.
        let config = RefineConfig {
            single_camera_sigma_max_mm: 0.0,
            ..RefineConfig::default()
        };
        let (s, markers, _) = refine_hips(&cloud, &truth, config);
        assert_eq!((s.single_camera, s.labelled), (0, 0));
        for &i in hips.iter() {
            assert!((markers[i].distance(truth[i]) - HIPS_OFFSET.length()).abs() < 1e-3);
        }
        // A camera farther than the depth error allows is not taken alone.
        let far = [seen(2, truth[hips[0]], 0.0)];
        let (s, _, _) = refine_hips(&far, &truth, RefineConfig::default());
        assert_eq!((s.single_camera, s.labelled), (0, 0));
    }

    #[test]
    fn a_fit_takes_single_camera_markers_as_rays_and_places_them_on_their_rays() {
        // Camera 0 alone sees five of the hips' markers, each 20-25 mm off along its ray
        // (about the depth error there): no similarity fits those points within 10 mm, but
        // the rays are exact across.
        let (truth, hips, cloud) = hips_near_camera_0(&[22.0, -25.0, 20.0, -22.0, 24.0]);
        let (s, markers, _) = refine_hips(&cloud, &truth, RefineConfig::default());
        assert_eq!(
            (s.single_camera, s.labelled, s.segments),
            (5, 5, 1),
            "{s:?}"
        );
        let o = centres()[0].unwrap_or(Vec3::ZERO);
        for &i in hips.iter() {
            let e = markers[i].distance(truth[i]);
            assert!(e < 12.0, "marker {i}: {e} mm");
        }
        for &i in &hips[..5] {
            let u = (truth[i] - o).normalize();
            let rel = markers[i] - o;
            assert!(
                (rel - u * rel.dot(u)).length() < 0.1,
                "marker {i} off its ray"
            );
        }
        // As points, the fit fails (and drops a label): the markers keep their depth errors.
        let config = RefineConfig {
            segment_fit_ray_rounds: 0,
            ..RefineConfig::default()
        };
        let (s, markers, _) = refine_hips(&cloud, &truth, config);
        assert_eq!(s.segments, 0, "{s:?}");
        assert!(
            hips[..5]
                .iter()
                .any(|&i| markers[i].distance(truth[i]) > 19.0)
        );
    }

    #[test]
    fn a_near_single_camera_point_no_marker_takes_is_left_to_ray_tracking() {
        // Measured by cameras 0 and 1 in one set; in the next camera 0 alone sees it, 1.1 m
        // away and 60 mm too far along its ray (beyond the track gate), and the model puts it
        // 200 mm off (beyond the label gate): tracking places it on the ray.
        let a = Vec3::new(0.0, 1000.0, 1200.0);
        let mut joints = [Vec3::new(0.0, 950.0, 0.0); JOINT_COUNT];
        let mut m = [Vec3::new(0.0, 5000.0, 0.0); MARKER_COUNT];
        m[0] = a + Vec3::new(30.0, 0.0, 0.0);
        let mut r = Refiner::new(RefineConfig::default());
        let s = r.refine(
            &[seen(0, a, 10.0), seen(1, a, -20.0)],
            &centres(),
            &mut m,
            &mut joints,
            false,
        );
        assert_eq!((s.triangulated, s.labelled), (1, 1));
        m[0] = a + Vec3::new(0.0, 200.0, 0.0);
        let s = r.refine(&[seen(0, a, 60.0)], &centres(), &mut m, &mut joints, true);
        assert_eq!(
            (s.single_camera, s.labelled, s.ray_tracked),
            (1, 0, 1),
            "{s:?}"
        );
        assert_eq!(r.measured_by(0), Some(1));
        assert!(m[0].distance(a) < 12.0, "{} mm", m[0].distance(a));
    }

    #[test]
    fn bad_configuration_is_named() {
        let c = RefineConfig {
            label_gate_mm: -1.0,
            ..RefineConfig::default()
        };
        assert_eq!(
            c.validate(),
            Err(RefineConfigError::NotPositive("label_gate_mm"))
        );
        for (c, name) in [
            (
                RefineConfig {
                    subject_prior_fits: 0.0,
                    ..RefineConfig::default()
                },
                "subject_prior_fits",
            ),
            (
                RefineConfig {
                    subject_max_fits: 0,
                    ..RefineConfig::default()
                },
                "subject_max_fits",
            ),
            (
                RefineConfig {
                    limb_filter_process_mm: -1.0,
                    ..RefineConfig::default()
                },
                "limb_filter_process_mm",
            ),
            (
                RefineConfig {
                    limb_filter_unfitted_sigma_mm: 0.0,
                    ..RefineConfig::default()
                },
                "limb_filter_unfitted_sigma_mm",
            ),
            (
                RefineConfig {
                    limb_filter_marker_weight: f32::NAN,
                    ..RefineConfig::default()
                },
                "limb_filter_marker_weight",
            ),
            (
                RefineConfig {
                    segment_match_share: -0.1,
                    ..RefineConfig::default()
                },
                "segment_match_share",
            ),
            (
                RefineConfig {
                    segment_ray_sigma_mm: 0.0,
                    ..RefineConfig::default()
                },
                "segment_ray_sigma_mm",
            ),
            (
                RefineConfig {
                    segment_ray_gate_mm: f32::NAN,
                    ..RefineConfig::default()
                },
                "segment_ray_gate_mm",
            ),
            (
                RefineConfig {
                    segment_hinge_gate_mm: -5.0,
                    ..RefineConfig::default()
                },
                "segment_hinge_gate_mm",
            ),
            (
                RefineConfig {
                    segment_hinge_sigma_mm: 0.0,
                    ..RefineConfig::default()
                },
                "segment_hinge_sigma_mm",
            ),
            (
                RefineConfig {
                    segment_match_ray_gate_mm: f32::INFINITY,
                    ..RefineConfig::default()
                },
                "segment_match_ray_gate_mm",
            ),
            (
                RefineConfig {
                    single_camera_sigma_max_mm: -1.0,
                    ..RefineConfig::default()
                },
                "single_camera_sigma_max_mm",
            ),
            (
                RefineConfig {
                    segment_fit_ray_sigma_mm: 0.0,
                    ..RefineConfig::default()
                },
                "segment_fit_ray_sigma_mm",
            ),
            (
                RefineConfig {
                    model_filter_alpha: 0.0,
                    ..RefineConfig::default()
                },
                "model_filter_alpha",
            ),
            (
                RefineConfig {
                    model_filter_reset_mm: f32::NAN,
                    ..RefineConfig::default()
                },
                "model_filter_reset_mm",
            ),
            (
                RefineConfig {
                    model_filter_beta: -0.1,
                    ..RefineConfig::default()
                },
                "model_filter_beta",
            ),
        ] {
            assert_eq!(c.validate(), Err(RefineConfigError::NotPositive(name)));
        }
        let alpha = RefineConfig {
            model_filter_alpha: 1.5,
            ..RefineConfig::default()
        };
        assert!(matches!(
            alpha.validate(),
            Err(RefineConfigError::OutOfRange("model_filter_alpha", _))
        ));
        let beta = RefineConfig {
            model_filter_alpha: 0.7,
            model_filter_beta: 2.6,
            ..RefineConfig::default()
        };
        let e = beta.validate().unwrap_err();
        assert_eq!(
            std::format!("{e}"),
            "refine.model_filter_beta must be under 4 - 2 * model_filter_alpha (the filter would grow without bound)"
        );
        assert!(RefineConfig::default().validate().is_ok());
    }
}
