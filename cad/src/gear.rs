//! The parametric reference LIGA gear of Chinn et al. (2004): 62 involute teeth on a
//! 664 µm addendum circle, a rim, web arms with filleted windows, an outer hub and a bore
//! cut by two keyway flats, extruded 150 µm.
//!
//! The gear is drawn as a 2-D mask [`Profile`] (the way a LIGA x-ray mask is drawn) and
//! extruded by [`crate::extrude::extrude`]. Every dimension and every sidewall draft is a
//! field of [`GearParams`], so an as-built variant is one struct literal away:
//!
//! ```
//! use mesometry_cad::gear::{liga_gear, GearParams};
//! let as_built = GearParams { bore_radius: 101.0, thickness: 161.0, inner_hub_draft_deg: 0.4, ..Default::default() };
//! let m = liga_gear(&as_built).unwrap();
//! assert_eq!(m.features.iter().find(|f| f.name == "inner hub").unwrap().nominal("radius"), Some(101.0));
//! ```
//!
//! # Layout of the default gear
//! * 62 teeth, module 664/64 = 10.375 µm, 20° pressure angle, standard addendum (1·m,
//!   tip radius 332 µm) and dedendum (1.25·m, root radius 308.656 µm). Since the root circle
//!   lies outside the base circle (302.229 µm) each flank is involute from root to tip.
//! * Flanks: 13 planar facets each, vertices on the exact involute, equally spaced in
//!   roll angle (or one clamped cubic B-spline each, [`FlankKind::Spline`]). Tip: one planar
//!   facet (a chord of the addendum circle, sagitta 0.02 µm); root: two planar facets
//!   (chords of the root circle, sagitta 0.02 µm), so that — like the paper's CAD model —
//!   the addendum circle is not a cylinder datum.
//! * Rim from the root circle down to the web circle (radius 275 µm); 5 straight web arms
//!   40 µm wide; each of the 5 windows has its 4 corners filleted with 10 µm radius.
//! * Outer hub radius 150 µm, bore radius 100 µm cut by two keyway flats 90 µm from the
//!   axis (normals ±y), leaving the "two half cylinders that comprise the inner hub".
//!
//! Face count of the default gear: planes = 62·(2·13 + 1 + 2) flank/tip/root facets,
//! plus 10 arm sides, 2 keyway flats, top and bottom = 1812 (paper: 1814); cylinders =
//! 2 inner hub, 5 outer hub, 5 web ring and 20 window fillets = 32 (paper: 32).
use crate::error::CadError;
use crate::extrude::{extrude, ExtrudeOptions};
use crate::profile::{Profile, ProfileEdge, ProfileLoop, ProfileSegment};
use mesometry_core::{Model, Nominal};
use std::f64::consts::{PI, TAU};

/// Feature names of the paper's Table 2, with their letters.
pub const TABLE2_FEATURES: [(&str, &str); 7] = [
    ("inner hub", "A"),
    ("outer hub", "B"),
    ("web ring", "C"),
    ("addendum circle", "D"),
    ("keyway flat", "E"),
    ("web arm", "F"),
    ("gear profile", "G"),
];

/// How the involute flanks are drawn.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FlankKind {
    /// Each flank as this many planar facets whose vertices lie on the exact involute,
    /// equally spaced in roll angle.
    Facets(usize),
    /// Each flank as one clamped cubic B-spline sidewall approximating the involute to
    /// within [`SPLINE_FLANK_TOLERANCE`].
    Spline,
}

/// Largest distance (µm) between a B-spline flank and the exact involute.
pub const SPLINE_FLANK_TOLERANCE: f64 = 1e-4;

/// All dimensions (µm) and sidewall drafts (degrees) of the LIGA gear.
/// `Default` is the nominal gear of the reference paper.
///
/// Drafts follow [`ProfileEdge::draft_deg`]: positive tilts the wall away from the
/// material going up (+z).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GearParams {
    /// Number of teeth.
    pub teeth: usize,
    /// Module m (µm): pitch diameter / teeth.
    pub module: f64,
    /// Pressure angle at the pitch circle (degrees).
    pub pressure_angle_deg: f64,
    /// Addendum (tip) circle radius (µm).
    pub addendum_radius: f64,
    /// Root (dedendum) circle radius (µm).
    pub root_radius: f64,
    /// Circular backlash: the tooth thickness at the pitch circle is `π·m/2 − backlash`.
    pub backlash: f64,
    /// Flank representation.
    pub flank: FlankKind,
    /// Planar facets across each tooth tip (chords of the addendum circle), ≥ 1.
    pub tip_facets: usize,
    /// Planar facets across each tooth-space root (chords of the root circle), ≥ 1.
    pub root_facets: usize,
    /// Angle of the centre line of tooth 0 from +x (degrees).
    pub tooth_phase_deg: f64,
    /// Web circle radius: the inner radius of the rim (µm).
    pub web_ring_radius: f64,
    /// Number of web arms, ≥ 1.
    pub web_arms: usize,
    /// Width of each (parallel-sided) web arm (µm).
    pub web_arm_width: f64,
    /// Angle of the centre line of web arm 0 from +x (degrees).
    pub web_arm_phase_deg: f64,
    /// Radius of the fillets in the four corners of each window (µm); 0 = sharp corners.
    pub window_fillet_radius: f64,
    /// Outer hub radius (µm).
    pub outer_hub_radius: f64,
    /// Bore (inner hub) radius (µm).
    pub bore_radius: f64,
    /// Distance of each of the two keyway flats from the axis (µm), < `bore_radius`; the
    /// flats are the lines y = ±distance.
    pub keyway_flat_distance: f64,
    /// Gear thickness (extrusion height, µm); the bottom face is at z = 0.
    pub thickness: f64,
    /// Draft of the inner hub (bore) walls.
    pub inner_hub_draft_deg: f64,
    /// Draft of the keyway flats.
    pub keyway_flat_draft_deg: f64,
    /// Draft of the outer hub walls.
    pub outer_hub_draft_deg: f64,
    /// Draft of the web ring (inner rim) walls.
    pub web_ring_draft_deg: f64,
    /// Draft of the web arm walls and window fillets.
    pub web_arm_draft_deg: f64,
    /// Draft of the flanks and root facets (not supported with [`FlankKind::Spline`]).
    pub gear_profile_draft_deg: f64,
    /// Draft of the tip facets.
    pub addendum_draft_deg: f64,
    /// Chordal tolerance of the tessellation (µm).
    pub chordal_tolerance: f64,
    /// The tooth rotated by [`GearParams::tooth_shift_um`] (an injected single-pitch error),
    /// by tooth *number*: tooth 0 is the tooth whose centre line is nearest the +x axis
    /// (angle nearest 0 in (−π, π], ties as [`f64::round`]), numbers increase
    /// counter-clockwise — see [`GearParams::tooth_centre_angle`]. The same numbering is
    /// used by the `gear` analysis. Must be below `teeth`.
    pub shifted_tooth: usize,
    /// Rigid rotation of tooth [`GearParams::shifted_tooth`] about the gear axis, as the
    /// arc length it moves along the pitch circle (µm; positive = counter-clockwise): the
    /// tooth turns by `tooth_shift_um / pitch_radius` radians, its flanks and tip with
    /// it, and the root facets on either side stretch or shrink (staying chords of the
    /// root circle) so the outline stays closed. |shift| must stay below a quarter of the
    /// tooth space on the pitch circle (`(π·m/2 + backlash)/4`). 0 = the nominal gear.
    pub tooth_shift_um: f64,
}

impl Default for GearParams {
    fn default() -> Self {
        let teeth = 62;
        let module = 664.0 / 64.0;
        let pitch_radius = module * teeth as f64 / 2.0;
        GearParams {
            teeth,
            module,
            pressure_angle_deg: 20.0,
            addendum_radius: pitch_radius + module,
            root_radius: pitch_radius - 1.25 * module,
            backlash: 0.0,
            flank: FlankKind::Facets(13),
            tip_facets: 1,
            root_facets: 2,
            tooth_phase_deg: 0.0,
            web_ring_radius: 275.0,
            web_arms: 5,
            web_arm_width: 40.0,
            // Not a multiple of 18°: the arms then share no mirror axis with the keyway
            // flats (axes at multiples of 90°), so the nominal profile is chiral and a scan
            // in any orientation — even upside down — has exactly one best pose.
            web_arm_phase_deg: 100.0,
            window_fillet_radius: 10.0,
            outer_hub_radius: 150.0,
            bore_radius: 100.0,
            keyway_flat_distance: 90.0,
            thickness: 150.0,
            inner_hub_draft_deg: 0.0,
            keyway_flat_draft_deg: 0.0,
            outer_hub_draft_deg: 0.0,
            web_ring_draft_deg: 0.0,
            web_arm_draft_deg: 0.0,
            gear_profile_draft_deg: 0.0,
            addendum_draft_deg: 0.0,
            chordal_tolerance: 0.05,
            shifted_tooth: 0,
            tooth_shift_um: 0.0,
        }
    }
}

impl GearParams {
    /// Pitch circle radius `m·z/2` (µm).
    pub fn pitch_radius(&self) -> f64 {
        self.module * self.teeth as f64 / 2.0
    }

    /// Base circle radius `r_p·cos α` (µm).
    pub fn base_radius(&self) -> f64 {
        self.pitch_radius() * self.pressure_angle_deg.to_radians().cos()
    }

    /// Nominal tooth thickness at the pitch circle, `π·m/2 − backlash` (arc length, µm).
    pub fn pitch_tooth_thickness(&self) -> f64 {
        PI * self.module / 2.0 - self.backlash
    }

    /// Angle (radians, from +x, counter-clockwise) of the centre line of tooth `number`,
    /// numbered as the `gear` analysis numbers teeth: tooth 0 is the tooth whose centre
    /// line is nearest the +x axis, numbers increase counter-clockwise. With the pitch
    /// angle `τ = 2π/z` the centres are `tooth_phase_deg + j·τ`; tooth 0 is at the phase
    /// reduced to `[−τ/2, τ/2]` (`φ − τ·round(φ/τ)`), tooth n at that plus `n·τ`.
    ///
    /// # Example
    /// ```
    /// use mesometry_cad::gear::GearParams;
    /// let p = GearParams { tooth_phase_deg: 4.0, ..Default::default() }; // pitch angle 5.8°
    /// let tau = std::f64::consts::TAU / 62.0;
    /// assert!((p.tooth_centre_angle(0) - (4f64.to_radians() - tau)).abs() < 1e-12);
    /// assert!((p.tooth_centre_angle(1) - 4f64.to_radians()).abs() < 1e-12);
    /// ```
    pub fn tooth_centre_angle(&self, number: usize) -> f64 {
        let tau = TAU / self.teeth as f64;
        let phase = self.tooth_phase_deg.to_radians();
        phase - tau * (phase / tau).round() + tau * number as f64
    }

    /// Radial runout F_r (µm) that [`GearParams::tooth_shift_um`] alone causes, for a ball
    /// that touches the nominal flanks on the pitch circle, exact for ideal involute
    /// flanks (the truth the `gear` analysis's runout row is checked against). A point at
    /// distance L along a base-circle tangent from its tangent point lies L − r_b·t from
    /// the involute of roll angle t on that tangent; a ball between the left flank of the
    /// tooth at 0 (turned by δ_L) and the right flank of the tooth at τ (turned by δ_R) thus
    /// has its centre on the bisector with `L − r_b·atan(L/r_b) = ρ + r_b·(ψ_b − τ/2 +
    /// (δ_L − δ_R)/2)`, R = √(L² + r_b²), ρ = L₀ − r_b·tan α the ball radius and
    /// L₀ = r_b·tan(τ/2 − ψ_b + tan α) its nominal centre. The shifted tooth opens the space
    /// on one side and closes the other: F_r = R(δ_L = δ) − R(δ_R = δ) for δ > 0.
    ///
    /// # Example
    /// ```
    /// use mesometry_cad::gear::GearParams;
    /// let p = GearParams { tooth_shift_um: 3.0, ..Default::default() };
    /// let fr = p.shifted_tooth_runout();
    /// // First order: r_b·(δ/r_p)/sin α_C with α_C the pressure angle at the ball centre.
    /// assert!(fr > 7.6 && fr < 7.8, "{fr}");
    /// assert_eq!(GearParams::default().shifted_tooth_runout(), 0.0);
    /// ```
    pub fn shifted_tooth_runout(&self) -> f64 {
        if self.tooth_shift_um == 0.0 {
            return 0.0;
        }
        let (rb, rp) = (self.base_radius(), self.pitch_radius());
        let alpha = self.pressure_angle_deg.to_radians();
        let tau = TAU / self.teeth as f64;
        let psi_b = self.base_half_angle();
        let l0 = rb * (tau / 2.0 - psi_b + alpha.tan()).tan();
        let rho = l0 - rb * alpha.tan();
        let f = |l: f64| l - rb * (l / rb).atan();
        let centre_radius = |dl: f64, dr: f64| {
            let target = rho + rb * (psi_b - tau / 2.0 + (dl - dr) / 2.0);
            let (mut a, mut b) = (0.0, 10.0 * l0);
            for _ in 0..200 {
                let m = 0.5 * (a + b);
                if f(m) < target {
                    a = m;
                } else {
                    b = m;
                }
            }
            (0.5 * (a + b)).hypot(rb)
        };
        let d = self.tooth_shift_um.abs() / rp;
        centre_radius(d, 0.0) - centre_radius(0.0, d)
    }

    /// The index `j` of the loop that draws tooth centres at `tooth_phase_deg + j·τ` for
    /// tooth number `number` ([`GearParams::tooth_centre_angle`]).
    fn tooth_loop_index(&self, number: usize) -> usize {
        let z = self.teeth as i64;
        let tau = TAU / self.teeth as f64;
        let k = (self.tooth_phase_deg.to_radians() / tau).round() as i64;
        (number as i64 - k).rem_euclid(z) as usize
    }

    /// Half the angular tooth thickness at the base circle, `ψ_b = s/(2 r_p) + inv α`.
    fn base_half_angle(&self) -> f64 {
        let a = self.pressure_angle_deg.to_radians();
        self.pitch_tooth_thickness() / (2.0 * self.pitch_radius()) + (a.tan() - a)
    }

    /// Half the angular tooth thickness at radius `r` (radians).
    pub fn half_tooth_angle(&self, r: f64) -> f64 {
        let rb = self.base_radius();
        let t = roll_angle(r, rb);
        self.base_half_angle() - (t - t.atan())
    }

    /// Checks every parameter; the error names the offending one.
    pub fn validate(&self) -> Result<(), CadError> {
        let bad = |m: String| Err(CadError::InvalidParameter(m));
        let lengths = [
            ("module", self.module),
            ("addendum_radius", self.addendum_radius),
            ("root_radius", self.root_radius),
            ("web_ring_radius", self.web_ring_radius),
            ("web_arm_width", self.web_arm_width),
            ("outer_hub_radius", self.outer_hub_radius),
            ("bore_radius", self.bore_radius),
            ("keyway_flat_distance", self.keyway_flat_distance),
            ("thickness", self.thickness),
            ("chordal_tolerance", self.chordal_tolerance),
        ];
        for (n, v) in lengths {
            if !(v.is_finite() && v > 0.0) {
                return bad(format!("{n} = {v} must be finite and positive"));
            }
        }
        if !(self.window_fillet_radius.is_finite() && self.window_fillet_radius >= 0.0) {
            return bad(format!("window_fillet_radius = {} must be ≥ 0", self.window_fillet_radius));
        }
        if !(self.backlash.is_finite() && self.tooth_phase_deg.is_finite() && self.web_arm_phase_deg.is_finite()) {
            return bad("backlash and phases must be finite".into());
        }
        let drafts = [
            ("inner_hub_draft_deg", self.inner_hub_draft_deg),
            ("keyway_flat_draft_deg", self.keyway_flat_draft_deg),
            ("outer_hub_draft_deg", self.outer_hub_draft_deg),
            ("web_ring_draft_deg", self.web_ring_draft_deg),
            ("web_arm_draft_deg", self.web_arm_draft_deg),
            ("gear_profile_draft_deg", self.gear_profile_draft_deg),
            ("addendum_draft_deg", self.addendum_draft_deg),
        ];
        for (n, v) in drafts {
            if !(v.is_finite() && v.abs() < 45.0) {
                return bad(format!("{n} = {v}° must be finite and within ±45°"));
            }
        }
        if self.teeth < 3 {
            return bad(format!("teeth = {} must be at least 3", self.teeth));
        }
        if !(self.pressure_angle_deg > 0.0 && self.pressure_angle_deg < 45.0) {
            return bad(format!("pressure_angle_deg = {} must be within (0°, 45°)", self.pressure_angle_deg));
        }
        if self.flank == FlankKind::Facets(0) {
            return bad("flank facet count must be ≥ 1".into());
        }
        if self.tip_facets == 0 || self.root_facets == 0 {
            return bad("tip_facets and root_facets must be ≥ 1".into());
        }
        if self.root_radius >= self.addendum_radius {
            return bad(format!(
                "root_radius {} must be below addendum_radius {}",
                self.root_radius, self.addendum_radius
            ));
        }
        if self.half_tooth_angle(self.addendum_radius) <= 0.0 {
            return bad(format!("the teeth are pointed below the addendum radius {}", self.addendum_radius));
        }
        let pitch_half = PI / self.teeth as f64;
        if self.half_tooth_angle(self.root_radius.max(self.base_radius())) >= pitch_half {
            return bad("the teeth overlap at the root: backlash too negative or root too small".into());
        }
        if self.web_ring_radius >= self.root_radius {
            return bad(format!(
                "web_ring_radius {} must be below root_radius {}",
                self.web_ring_radius, self.root_radius
            ));
        }
        if self.outer_hub_radius >= self.web_ring_radius {
            return bad(format!(
                "outer_hub_radius {} must be below web_ring_radius {}",
                self.outer_hub_radius, self.web_ring_radius
            ));
        }
        if self.bore_radius >= self.outer_hub_radius {
            return bad(format!(
                "bore_radius {} must be below outer_hub_radius {}",
                self.bore_radius, self.outer_hub_radius
            ));
        }
        if self.keyway_flat_distance >= self.bore_radius {
            return bad(format!(
                "keyway_flat_distance {} must be below bore_radius {}",
                self.keyway_flat_distance, self.bore_radius
            ));
        }
        if self.web_arms == 0 {
            return bad("web_arms must be ≥ 1".into());
        }
        if self.shifted_tooth >= self.teeth {
            return bad(format!("shifted_tooth = {} must be below teeth = {}", self.shifted_tooth, self.teeth));
        }
        let space = PI * self.module / 2.0 + self.backlash;
        if !(self.tooth_shift_um.is_finite() && self.tooth_shift_um.abs() < space / 4.0) {
            return bad(format!(
                "tooth_shift_um = {} must be finite and below a quarter of the tooth space ({:.4} µm)",
                self.tooth_shift_um,
                space / 4.0
            ));
        }
        let root_gap = pitch_half * 2.0 - 2.0 * self.half_tooth_angle(self.root_radius.max(self.base_radius()));
        if self.tooth_shift_um.abs() / self.pitch_radius() >= root_gap {
            return bad(format!("tooth_shift_um = {} closes a root gap", self.tooth_shift_um));
        }
        // The windows must keep a positive arc on both the hub and the ring once the
        // fillets are in: checked on the window geometry itself.
        window_corners(self).map(|_| ())
    }
}

/// Roll angle t of the involute point at radius r: r = r_b·√(1 + t²); 0 inside the base circle.
fn roll_angle(r: f64, rb: f64) -> f64 {
    if r <= rb {
        0.0
    } else {
        ((r / rb).powi(2) - 1.0).sqrt()
    }
}

type P2 = [f64; 2];

fn rot(p: P2, a: f64) -> P2 {
    let (s, c) = a.sin_cos();
    [c * p[0] - s * p[1], s * p[0] + c * p[1]]
}

fn add(a: P2, b: P2) -> P2 {
    [a[0] + b[0], a[1] + b[1]]
}

fn polar(r: f64, a: f64) -> P2 {
    [r * a.cos(), r * a.sin()]
}

fn line(from: P2, to: P2) -> ProfileSegment {
    ProfileSegment::Line { from, to }
}

/// The arc about `center` from `from` to `to`, counter-clockwise when `ccw`.
fn arc(center: P2, from: P2, to: P2, ccw: bool) -> ProfileSegment {
    let a0 = (from[1] - center[1]).atan2(from[0] - center[0]);
    let a1 = (to[1] - center[1]).atan2(to[0] - center[0]);
    let radius = (from[0] - center[0]).hypot(from[1] - center[1]);
    let mut sweep = (a1 - a0).rem_euclid(TAU);
    if !ccw {
        sweep -= TAU;
    }
    ProfileSegment::Arc { center, radius, start_angle: a0, sweep }
}

/// Involute of the base circle radius `rb` starting at angle 0, unwinding counter-clockwise,
/// at roll angle t, and its derivative d/dt.
fn involute(rb: f64, t: f64) -> (P2, P2) {
    let (s, c) = t.sin_cos();
    ([rb * (c + t * s), rb * (s - t * c)], [rb * t * c, rb * t * s])
}

/// A flank of the tooth centred on +x, right (clockwise) side, from the root upwards, as
/// segments; the left flank is its mirror image in the x axis.
fn right_flank(p: &GearParams) -> Vec<ProfileSegment> {
    let rb = p.base_radius();
    let psi_b = p.base_half_angle();
    let (t0, t1) = (roll_angle(p.root_radius, rb), roll_angle(p.addendum_radius, rb));
    let at = |t: f64| rot(involute(rb, t).0, -psi_b);
    let mut segs = Vec::new();
    if p.root_radius < rb {
        // Below the base circle the flank continues radially (standard practice).
        segs.push(line(polar(p.root_radius, -psi_b), at(0.0)));
    }
    match p.flank {
        FlankKind::Facets(n) => {
            let pts: Vec<P2> = (0..=n).map(|i| at(t0 + (t1 - t0) * i as f64 / n as f64)).collect();
            segs.extend(pts.windows(2).map(|w| line(w[0], w[1])));
        }
        FlankKind::Spline => segs.push(involute_spline(rb, t0, t1, -psi_b)),
    }
    segs
}

/// A clamped cubic B-spline through the involute of base radius `rb` from roll angle t0 to
/// t1, rotated by `phase`: piecewise cubic Hermite interpolation on uniform pieces in t
/// (value and tangent exact at every knot, so the curve is C¹), written as Bézier pieces
/// joined with triple knots. Pieces are doubled until the sampled deviation from the
/// involute is below a fifth of [`SPLINE_FLANK_TOLERANCE`].
fn involute_spline(rb: f64, t0: f64, t1: f64, phase: f64) -> ProfileSegment {
    let mut n = 1usize;
    loop {
        let h = (t1 - t0) / n as f64;
        let mut cps: Vec<P2> = Vec::with_capacity(3 * n + 1);
        let mut worst: f64 = 0.0;
        for k in 0..n {
            let (a, b) = (t0 + h * k as f64, t0 + h * (k + 1) as f64);
            let ((pa, da), (pb, db)) = (involute(rb, a), involute(rb, b));
            let q = [
                pa,
                [pa[0] + h / 3.0 * da[0], pa[1] + h / 3.0 * da[1]],
                [pb[0] - h / 3.0 * db[0], pb[1] - h / 3.0 * db[1]],
                pb,
            ];
            for s in 1..64 {
                let u = s as f64 / 64.0;
                let c = bezier3(&q, u);
                let e = involute(rb, a + h * u).0;
                worst = worst.max((c[0] - e[0]).hypot(c[1] - e[1]));
            }
            if k == 0 {
                cps.push(q[0]);
            }
            cps.extend_from_slice(&q[1..]);
        }
        if worst <= SPLINE_FLANK_TOLERANCE / 5.0 || n >= 1024 {
            let mut knots = vec![t0; 4];
            for k in 1..n {
                let t = t0 + h * k as f64;
                knots.extend_from_slice(&[t, t, t]);
            }
            knots.extend_from_slice(&[t1; 4]);
            let control_points = cps.into_iter().map(|c| rot(c, phase)).collect();
            return ProfileSegment::Spline { degree: 3, knots, control_points, weights: None };
        }
        n *= 2;
    }
}

fn bezier3(q: &[P2; 4], u: f64) -> P2 {
    let w = 1.0 - u;
    let b = [w * w * w, 3.0 * w * w * u, 3.0 * w * u * u, u * u * u];
    [
        b.iter().zip(q).map(|(b, p)| b * p[0]).sum(),
        b.iter().zip(q).map(|(b, p)| b * p[1]).sum(),
    ]
}

/// Mirror of a segment in the x axis, traversed in the opposite direction.
fn mirror_reversed(s: &ProfileSegment) -> ProfileSegment {
    let m = |p: P2| [p[0], -p[1]];
    match s {
        ProfileSegment::Line { from, to } => line(m(*to), m(*from)),
        ProfileSegment::Arc { center, radius, start_angle, sweep } => ProfileSegment::Arc {
            center: m(*center),
            radius: *radius,
            // Mirroring negates angles; reversing swaps the ends (sign of sweep kept).
            start_angle: -(start_angle + sweep),
            sweep: *sweep,
        },
        ProfileSegment::Spline { degree, knots, control_points, weights } => {
            let (a, b) = (knots[0], knots[knots.len() - 1]);
            ProfileSegment::Spline {
                degree: *degree,
                knots: knots.iter().rev().map(|k| a + b - k).collect(),
                control_points: control_points.iter().rev().map(|p| m(*p)).collect(),
                weights: weights.as_ref().map(|w| w.iter().rev().copied().collect()),
            }
        }
    }
}

fn rotate_segment(s: &ProfileSegment, a: f64) -> ProfileSegment {
    match s {
        ProfileSegment::Line { from, to } => line(rot(*from, a), rot(*to, a)),
        ProfileSegment::Arc { center, radius, start_angle, sweep } => ProfileSegment::Arc {
            center: rot(*center, a),
            radius: *radius,
            start_angle: start_angle + a,
            sweep: *sweep,
        },
        ProfileSegment::Spline { degree, knots, control_points, weights } => ProfileSegment::Spline {
            degree: *degree,
            knots: knots.clone(),
            control_points: control_points.iter().map(|p| rot(*p, a)).collect(),
            weights: weights.clone(),
        },
    }
}

/// `n` chords of the circle of radius r about the origin from point `from` to point `to`
/// (counter-clockwise); the end points are taken as given so the loop closes exactly.
fn chords(r: f64, from: P2, to: P2, n: usize) -> Vec<ProfileSegment> {
    let a0 = from[1].atan2(from[0]);
    let a1 = a0 + (to[1].atan2(to[0]) - a0).rem_euclid(TAU);
    let mut pts: Vec<P2> = vec![from];
    pts.extend((1..n).map(|i| polar(r, a0 + (a1 - a0) * i as f64 / n as f64)));
    pts.push(to);
    pts.windows(2).map(|w| line(w[0], w[1])).collect()
}

fn seg_start(s: &ProfileSegment) -> P2 {
    match s {
        ProfileSegment::Line { from, .. } => *from,
        ProfileSegment::Arc { center, radius, start_angle, .. } => add(polar(*radius, *start_angle), *center),
        ProfileSegment::Spline { control_points, .. } => control_points[0],
    }
}

fn seg_end(s: &ProfileSegment) -> P2 {
    match s {
        ProfileSegment::Line { to, .. } => *to,
        ProfileSegment::Arc { center, radius, start_angle, sweep } => {
            add(polar(*radius, start_angle + sweep), *center)
        }
        ProfileSegment::Spline { control_points, .. } => control_points[control_points.len() - 1],
    }
}


/// The toothed outline, counter-clockwise.
fn outer_loop(p: &GearParams) -> ProfileLoop {
    let right = right_flank(p);
    let left: Vec<ProfileSegment> = right.iter().rev().map(mirror_reversed).collect();
    let pitch = TAU / p.teeth as f64;
    let (root_r, tip_r) = (seg_start(&right[0]), seg_end(&right[right.len() - 1]));
    let tip = chords(p.addendum_radius, tip_r, [tip_r[0], -tip_r[1]], p.tip_facets);
    let root = chords(p.root_radius, [root_r[0], -root_r[1]], rot(root_r, pitch), p.root_facets);
    let phase = p.tooth_phase_deg.to_radians();
    let (gp, ad) = (p.gear_profile_draft_deg, p.addendum_draft_deg);
    // The injected tooth shift: loop index of the shifted tooth and its rotation.
    let shifted = p.tooth_loop_index(p.shifted_tooth);
    let shift = p.tooth_shift_um / p.pitch_radius();
    let shift_of = |j: usize| if j == shifted { shift } else { 0.0 };
    let mut edges = Vec::new();
    for j in 0..p.teeth {
        let a = phase + pitch * j as f64;
        let (own, next) = (shift_of(j), shift_of((j + 1) % p.teeth));
        let mut push = |segs: &[ProfileSegment], feature: &str, draft: f64, a: f64| {
            for s in segs {
                edges.push(ProfileEdge::new(rotate_segment(s, a), Some(feature)).with_draft(draft));
            }
        };
        // Unshifted teeth take the original path, so that shift 0 is bit-identical.
        if own == 0.0 {
            push(&right, "gear profile", gp, a);
            push(&tip, "addendum circle", ad, a);
            push(&left, "gear profile", gp, a);
        } else {
            push(&right, "gear profile", gp, a + own);
            push(&tip, "addendum circle", ad, a + own);
            push(&left, "gear profile", gp, a + own);
        }
        if own == 0.0 && next == 0.0 {
            push(&root, "gear profile", gp, a);
        } else {
            // The root after a shifted tooth (or before one) runs from this tooth's left
            // flank foot to the next tooth's right flank foot, both where they now are.
            let from = rot([root_r[0], -root_r[1]], own);
            let to = rot(root_r, pitch + next);
            push(&chords(p.root_radius, from, to, p.root_facets), "gear profile", gp, a);
        }
    }
    ProfileLoop { edges }
}

/// The corner geometry of the window between arm 0 (centre line on +x) and arm 1, in the
/// frame of arm 0: for the hub corner and the ring corner next to arm 0, the fillet centre,
/// the tangent point on the arm side and the tangent point on the circle.
struct WindowCorners {
    hub: (P2, P2, P2),
    ring: (P2, P2, P2),
}

fn window_corners(p: &GearParams) -> Result<WindowCorners, CadError> {
    let (h, rho) = (p.web_arm_width / 2.0, p.window_fillet_radius);
    // Fillet centre on the line y = h + ρ, at distance R ± ρ from the axis (tangent
    // externally to the hub circle, internally to the ring circle).
    let corner = |big_r: f64, d: f64| -> Result<(P2, P2, P2), CadError> {
        let yc = h + rho;
        let x2 = d * d - yc * yc;
        if x2.is_nan() || x2 <= 0.0 {
            return Err(CadError::InvalidParameter(format!(
                "web arm width {} with fillet radius {rho} does not fit at radius {big_r}",
                p.web_arm_width
            )));
        }
        let c = [x2.sqrt(), yc];
        let on_circle = [c[0] * big_r / d, c[1] * big_r / d];
        Ok((c, [c[0], h], on_circle))
    };
    let hub = corner(p.outer_hub_radius, p.outer_hub_radius + rho)?;
    let ring = corner(p.web_ring_radius, p.web_ring_radius - rho)?;
    let spacing = TAU / p.web_arms as f64;
    // Both circle arcs of the window must keep a positive sweep, and the arm side must
    // keep a positive length between its fillets.
    for (name, pt) in [("outer hub", hub.2), ("web ring", ring.2)] {
        let half = pt[1].atan2(pt[0]);
        if 2.0 * half >= spacing - 1e-9 {
            return Err(CadError::InvalidParameter(format!(
                "{} web arms of width {} leave no {name} arc in the windows",
                p.web_arms, p.web_arm_width
            )));
        }
    }
    if ring.1[0] <= hub.1[0] {
        return Err(CadError::InvalidParameter(format!(
            "window fillet radius {rho} leaves no straight web arm side"
        )));
    }
    Ok(WindowCorners { hub, ring })
}

/// The window between arm k and arm k+1, counter-clockwise around the window.
fn window_loop(p: &GearParams, w: &WindowCorners, k: usize) -> ProfileLoop {
    let spacing = TAU / p.web_arms as f64;
    let a = p.web_arm_phase_deg.to_radians() + spacing * k as f64;
    let (rd, hd) = (p.web_arm_draft_deg, p.web_ring_draft_deg);
    let od = p.outer_hub_draft_deg;
    let my = |q: P2| [q[0], -q[1]];
    // Arm k+1's side is the mirror of arm k's in the window's bisector: in the frame of
    // arm k+1 it is the mirror image in its x axis.
    let (hc, hl, hcirc) = w.hub;
    let (rc, rl, rcirc) = w.ring;
    let b = a + spacing;
    let g0 = |q: P2| rot(q, a);
    let g1 = |q: P2| rot(my(q), b);
    let rho = p.window_fillet_radius;
    let mut edges = Vec::new();
    let mut e = |s: ProfileSegment, f: &str, d: f64| edges.push(ProfileEdge::new(s, Some(f)).with_draft(d));
    e(line(g0(hl), g0(rl)), "web arm", rd);
    if rho > 0.0 {
        e(arc(g0(rc), g0(rl), g0(rcirc), true), "web arm", rd);
    }
    e(arc([0.0, 0.0], g0(rcirc), g1(rcirc), true), "web ring", hd);
    if rho > 0.0 {
        e(arc(g1(rc), g1(rcirc), g1(rl), true), "web arm", rd);
    }
    e(line(g1(rl), g1(hl)), "web arm", rd);
    if rho > 0.0 {
        e(arc(g1(hc), g1(hl), g1(hcirc), true), "web arm", rd);
    }
    e(arc([0.0, 0.0], g1(hcirc), g0(hcirc), false), "outer hub", od);
    if rho > 0.0 {
        e(arc(g0(hc), g0(hcirc), g0(hl), true), "web arm", rd);
    }
    ProfileLoop { edges }
}

/// The bore: two arcs of the bore circle (the "two half cylinders") and two keyway flats
/// y = ±d, counter-clockwise around the hole.
fn bore_loop(p: &GearParams) -> ProfileLoop {
    let (r, d) = (p.bore_radius, p.keyway_flat_distance);
    let x = (r * r - d * d).sqrt();
    let (ih, kf) = (p.inner_hub_draft_deg, p.keyway_flat_draft_deg);
    let o = [0.0, 0.0];
    ProfileLoop {
        edges: vec![
            ProfileEdge::new(arc(o, [x, -d], [x, d], true), Some("inner hub")).with_draft(ih),
            ProfileEdge::new(line([x, d], [-x, d]), Some("keyway flat")).with_draft(kf),
            ProfileEdge::new(arc(o, [-x, d], [-x, -d], true), Some("inner hub")).with_draft(ih),
            ProfileEdge::new(line([-x, -d], [x, -d]), Some("keyway flat")).with_draft(kf),
        ],
    }
}

/// The gear's mask profile: the toothed outline, the windows, the bore.
///
/// # Example
/// ```
/// use mesometry_cad::gear::{gear_profile, GearParams};
/// let p = gear_profile(&GearParams::default()).unwrap();
/// assert_eq!(p.loops.len(), 1 + 5 + 1); // outline, 5 windows, bore
/// ```
pub fn gear_profile(p: &GearParams) -> Result<Profile, CadError> {
    p.validate()?;
    let w = window_corners(p)?;
    let mut loops = vec![outer_loop(p)];
    loops.extend((0..p.web_arms).map(|k| window_loop(p, &w, k)));
    loops.push(bore_loop(p));
    Ok(Profile { loops })
}

/// Builds the LIGA gear model: the extruded [`gear_profile`] with every face labelled by
/// its Table 2 feature (or `top` / `bottom`) and nominal values on the features.
///
/// # Example
/// ```
/// use mesometry_cad::gear::{liga_gear, GearParams};
/// let m = liga_gear(&GearParams::default()).unwrap();
/// let kinds = m.face_kind_counts();
/// assert_eq!(kinds["plane"], 1812);
/// assert_eq!(kinds["cylinder"], 32);
/// assert!(m.faces.iter().all(|f| f.feature.is_some()));
/// ```
pub fn liga_gear(p: &GearParams) -> Result<Model, CadError> {
    let profile = gear_profile(p)?;
    let opts = ExtrudeOptions {
        z_bottom: 0.0,
        z_top: p.thickness,
        chordal_tolerance: p.chordal_tolerance,
        name: "liga-gear".into(),
        top_feature: Some("top".into()),
        bottom_feature: Some("bottom".into()),
    };
    let mut model = extrude(&profile, &opts)?;
    model.analyses = ["gear", "sidewall", "defects"].map(String::from).to_vec();
    let nom = |name: &str, value: f64, unit: &str| Nominal { name: name.into(), value, unit: unit.into() };
    for f in &mut model.features {
        let letter = TABLE2_FEATURES.iter().find(|(n, _)| *n == f.name).map(|(_, l)| l.to_string());
        if letter.is_some() {
            f.label = letter;
        }
        let extra: Vec<Nominal> = match f.name.as_str() {
            "inner hub" => vec![nom("radius", p.bore_radius, "um"), nom("draft", p.inner_hub_draft_deg, "deg")],
            "outer hub" => vec![nom("radius", p.outer_hub_radius, "um"), nom("draft", p.outer_hub_draft_deg, "deg")],
            "web ring" => vec![nom("radius", p.web_ring_radius, "um"), nom("draft", p.web_ring_draft_deg, "deg")],
            "addendum circle" => vec![
                nom("radius", p.addendum_radius, "um"),
                nom("draft", p.addendum_draft_deg, "deg"),
            ],
            "keyway flat" => vec![
                nom("distance", p.keyway_flat_distance, "um"),
                nom("draft", p.keyway_flat_draft_deg, "deg"),
            ],
            "web arm" => vec![
                nom("count", p.web_arms as f64, "count"),
                nom("width", p.web_arm_width, "um"),
                nom("fillet_radius", p.window_fillet_radius, "um"),
                nom("draft", p.web_arm_draft_deg, "deg"),
            ],
            "gear profile" => vec![
                nom("teeth", p.teeth as f64, "count"),
                nom("module", p.module, "um"),
                nom("pressure_angle", p.pressure_angle_deg, "deg"),
                nom("pitch_radius", p.pitch_radius(), "um"),
                nom("base_radius", p.base_radius(), "um"),
                nom("root_radius", p.root_radius, "um"),
                nom("tooth_thickness", p.pitch_tooth_thickness(), "um"),
                nom("draft", p.gear_profile_draft_deg, "deg"),
            ],
            "top" => vec![nom("z", p.thickness, "um"), nom("thickness", p.thickness, "um")],
            "bottom" => vec![nom("z", 0.0, "um"), nom("thickness", p.thickness, "um")],
            _ => Vec::new(),
        };
        f.nominals.extend(extra);
    }
    Ok(model)
}
