//! The force estimators DOB, ASMO, SMADO and ASMADO (docs/spec/ASMADO.md), as pure steps.
//!
//! Each is `init`, `output` (everything that depends on the state at sample n alone, step 2 of
//! the spec's step order, the force value `u_f` included) and `update` (forward Euler to n+1
//! with the *applied* command, step 5). The per-joint functions take one joint's `Gains` and
//! state; the `*_n` functions run them over N joints, state and inputs as columns (structure of
//! arrays), a column holding one value for every joint or one per joint.
//!
//! Every right-hand side is written in the order of the Python it replaced, operation for
//! operation: IEEE arithmetic then gives the same bits (only `powf` comes from the platform).
//! DOB, SMADO and ASMO are the spec's reconstructions (the paper gives no equations for them).

/// Nominal model and gains of every estimator, one joint's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Gains {
    pub mass: f64,               // M_n
    pub damping: f64,            // B_n
    pub force_coeff: f64,        // k
    pub dob_gain: f64,           // ς
    pub r1: f64,
    pub alpha1: f64,
    pub gamma: f64,              // Γ
    pub r3: f64,
    pub r4: f64,
    pub alpha2: f64,
    pub psi_leak: f64,           // ε
    pub slope: f64,              // λ
    pub reach_gain: f64,         // κ
    pub adapt_gain1: f64,        // ϖ1
    pub adapt_gain2: f64,        // ϖ2
    pub adapt_threshold: f64,    // υ
    pub adapt_floor: f64,        // ϱ
    pub phi_max: f64,
    pub smado_gain: f64,         // φ_SMADO
    pub boundary_layer: f64,     // δ: sign(σ) → sat(σ/δ) in the assist (0: the paper's sign)
    pub sigma_dead_zone: f64,    // δ_σ: the assist and (14) see dz(σ, δ_σ)
    pub chi_boundary_layer: f64, // δ_χ: sign(χ) → sat(χ/δ_χ) in (6)–(8)
    pub coulomb: f64,            // modelled Coulomb friction F̂_c, added back to u_f
    pub coulomb_band: f64,       // |ẋ| over which F̂_c sign(ẋ) ramps through zero
    pub asmo_c: f64,
    pub asmo_gamma: f64,
    pub asmo_leak: f64,
}

/// The names of `Gains`' fields, in the order `Params::from_columns` takes them (the Python
/// `EstimatorParams`' fields; a test checks they agree).
pub const GAIN_NAMES: [&str; 27] = [
    "mass", "damping", "force_coeff", "dob_gain", "r1", "alpha1", "gamma", "r3", "r4", "alpha2",
    "psi_leak", "slope", "reach_gain", "adapt_gain1", "adapt_gain2", "adapt_threshold",
    "adapt_floor", "phi_max", "smado_gain", "boundary_layer", "sigma_dead_zone",
    "chi_boundary_layer", "coulomb", "coulomb_band", "asmo_c", "asmo_gamma", "asmo_leak",
];

impl Default for Gains {
    /// Table II of the paper, and the spec's defaults for what it does not give.
    fn default() -> Self {
        Gains {
            mass: 0.0025, damping: 0.04, force_coeff: 1.0, dob_gain: 100.0, r1: 1.0, alpha1: 1.0,
            gamma: 3.8, r3: 1.0, r4: 2.0, alpha2: 0.1, psi_leak: 100.0, slope: 1.0,
            reach_gain: 1.0, adapt_gain1: 0.5, adapt_gain2: 0.5, adapt_threshold: 0.13,
            adapt_floor: 0.001, phi_max: 0.5, smado_gain: 0.014, boundary_layer: 0.0,
            sigma_dead_zone: 0.0, chi_boundary_layer: 0.0, coulomb: 0.0, coulomb_band: 1.0,
            asmo_c: 1.0, asmo_gamma: 20.0, asmo_leak: 10.0,
        }
    }
}

impl Gains {
    pub fn from_array(v: &[f64; 27]) -> Gains {
        Gains {
            mass: v[0], damping: v[1], force_coeff: v[2], dob_gain: v[3], r1: v[4], alpha1: v[5],
            gamma: v[6], r3: v[7], r4: v[8], alpha2: v[9], psi_leak: v[10], slope: v[11],
            reach_gain: v[12], adapt_gain1: v[13], adapt_gain2: v[14], adapt_threshold: v[15],
            adapt_floor: v[16], phi_max: v[17], smado_gain: v[18], boundary_layer: v[19],
            sigma_dead_zone: v[20], chi_boundary_layer: v[21], coulomb: v[22], coulomb_band: v[23],
            asmo_c: v[24], asmo_gamma: v[25], asmo_leak: v[26],
        }
    }
}

/// The value of column `c` at joint `i`: a column of one value holds it for every joint.
#[inline]
pub fn at(c: &[f64], i: usize) -> f64 {
    if c.len() == 1 { c[0] } else { c[i] }
}

/// The joints that columns of these lengths describe: the longest; every other is 1 or that.
pub fn joints_of<I: IntoIterator<Item = usize>>(lens: I) -> Result<usize, String> {
    let lens: Vec<usize> = lens.into_iter().collect();
    let n = lens.iter().copied().max().unwrap_or(1).max(1);
    match lens.iter().find(|&&l| l != 1 && l != n) {
        Some(l) => Err(format!("a column of {l} values beside one of {n}: each holds 1 or {n}")),
        None => Ok(n),
    }
}

/// The gains of N joints as columns: each field one value for all joints or one per joint.
#[derive(Clone, Debug)]
pub struct Params {
    cols: Vec<Vec<f64>>,
    n: usize,
    gains: Vec<Gains>, // each joint's, built once (one for all when every field is one value)
}

impl Params {
    pub fn from_columns(cols: Vec<Vec<f64>>) -> Result<Params, String> {
        if cols.len() != GAIN_NAMES.len() {
            return Err(format!("{} estimator parameters, not {}", cols.len(), GAIN_NAMES.len()));
        }
        if let Some(k) = cols.iter().position(|c| c.is_empty()) {
            return Err(format!("estimator parameter {} has no value", GAIN_NAMES[k]));
        }
        let n = joints_of(cols.iter().map(|c| c.len()))?;
        Ok(Params::with_gains(cols, n))
    }

    fn with_gains(cols: Vec<Vec<f64>>, n: usize) -> Params {
        let per = if cols.iter().all(|c| c.len() == 1) { 1 } else { n };
        let gains = (0..per).map(|i| {
            let mut v = [0.0; 27];
            for (k, c) in cols.iter().enumerate() {
                v[k] = at(c, i);
            }
            Gains::from_array(&v)
        }).collect();
        Params { cols, n, gains }
    }

    pub fn uniform(g: &Gains, n: usize) -> Params {
        let v = [g.mass, g.damping, g.force_coeff, g.dob_gain, g.r1, g.alpha1, g.gamma, g.r3, g.r4,
                 g.alpha2, g.psi_leak, g.slope, g.reach_gain, g.adapt_gain1, g.adapt_gain2,
                 g.adapt_threshold, g.adapt_floor, g.phi_max, g.smado_gain, g.boundary_layer,
                 g.sigma_dead_zone, g.chi_boundary_layer, g.coulomb, g.coulomb_band, g.asmo_c,
                 g.asmo_gamma, g.asmo_leak];
        Params::with_gains(v.iter().map(|&x| vec![x]).collect(), n.max(1))
    }

    /// Joints the parameters describe (1 when every field is one value).
    pub fn joints(&self) -> usize {
        self.n
    }

    pub fn at(&self, i: usize) -> Gains {
        self.gains[if self.gains.len() == 1 { 0 } else { i }]
    }

    /// Joint i's gains, not copied (a step's inner loop asks for them per joint).
    #[inline]
    pub fn get(&self, i: usize) -> &Gains {
        &self.gains[if self.gains.len() == 1 { 0 } else { i }]
    }
}

/// What every estimator gives at sample n; fields an estimator has no use for are zero.
/// ASMO reuses `chi` for its velocity-observer error, `tau` for its output injection and
/// `phi_hat` for its adaptive gain L̂.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Output {
    pub u_f: f64,     // the force value the side uses and sends (15)
    pub t_hat: f64,   // the (adaptive) DOB's estimate T̂
    pub u_c: f64,     // the sliding-mode assist (13)
    pub sigma: f64,   // sliding variable (11)
    pub phi_hat: f64, // adaptive switching gain φ̂
    pub psi_hat: f64, // ψ̂ of (8)
    pub chi: f64,     // auxiliary error χ
    pub tau: f64,     // τ = r̂2 sign(χ)
    pub r2: f64,      // r̂2 of (7)
}

pub const OUTPUT_LEN: usize = 9;

impl Output {
    pub fn to_array(&self) -> [f64; OUTPUT_LEN] {
        [self.u_f, self.t_hat, self.u_c, self.sigma, self.phi_hat, self.psi_hat, self.chi,
         self.tau, self.r2]
    }

    pub fn from_array(v: &[f64; OUTPUT_LEN]) -> Output {
        Output { u_f: v[0], t_hat: v[1], u_c: v[2], sigma: v[3], phi_hat: v[4], psi_hat: v[5],
                 chi: v[6], tau: v[7], r2: v[8] }
    }

    fn lumped(u_f: f64, t_hat: f64) -> Output {
        let z = 0.0 * t_hat;
        Output { u_f, t_hat, u_c: z, sigma: z, phi_hat: z, psi_hat: z, chi: z, tau: z, r2: z }
    }
}

// -- the few non-arithmetic operations -----------------------------------------------------

/// sign(x), sign(0) = 0; NaN stays NaN (a non-finite state is never hidden).
#[inline]
pub fn sign(x: f64) -> f64 {
    // as selects, not branches: σ and χ change sign every few samples when they chatter
    let z = x * 0.0;
    let neg = if x < 0.0 { -1.0 } else { z };
    if x > 0.0 { 1.0 } else { neg }
}

#[inline]
pub fn clip(x: f64, lo: f64, hi: f64) -> f64 {
    if x < lo { lo } else if x > hi { hi } else { x }
}

/// The external force from the lumped disturbance estimate, as a reaction-force observer forms
/// it: the estimate is T_f − F_c sign(ẋ), so the modelled friction is added back (ramped over
/// ±coulomb_band so that velocity noise at rest does not flip it).
#[inline]
fn external(g: &Gains, lumped: f64, x2: f64) -> f64 {
    if g.coulomb == 0.0 { lumped } else { lumped + g.coulomb * clip(x2 / g.coulomb_band, -1.0, 1.0) }
}

/// x − d·sat(x/d): zero on |x| ≤ d, x ∓ d outside (d = 0 leaves x as is).
#[inline]
fn dead_zone(x: f64, d: f64) -> f64 {
    if d == 0.0 { x } else { x - d * clip(x / d, -1.0, 1.0) }
}

/// sign(x), or sat(x/d) with a boundary layer d > 0.
#[inline]
fn sign_or_sat(x: f64, d: f64) -> f64 {
    if d > 0.0 { clip(x / d, -1.0, 1.0) } else { sign(x) }
}

/// sign(χ) of (6)–(8), or sat(χ/δ_χ).
#[inline]
fn chi_switch(g: &Gains, chi: f64) -> f64 {
    sign_or_sat(chi, g.chi_boundary_layer)
}

/// sign(σ) of (13)–(14), or sat(σ/δ).
#[inline]
fn switch(g: &Gains, sigma: f64) -> f64 {
    sign_or_sat(sigma, g.boundary_layer)
}

/// σ of (11) through the dead zone δ_σ, and ė of (10).
#[inline]
fn sliding(g: &Gains, x1: f64, x2: f64, x1n: f64, x2n: f64) -> (f64, f64) {
    let ed = x2 - x2n;
    (dead_zone(g.slope * (x1 - x1n) + ed, g.sigma_dead_zone), ed)
}

/// u_c of (13) with switching gain φ.
#[inline]
fn assist(g: &Gains, phi: f64, sigma: f64, ed: f64) -> f64 {
    phi * switch(g, sigma) + g.reach_gain * sigma + (g.mass * g.slope - g.damping) * ed
}

/// T̂ = ζ + ς M_n x2.
#[inline]
fn dob_estimate(g: &Gains, zeta: f64, x2: f64) -> f64 {
    zeta + g.dob_gain * g.mass * x2
}

/// ζ of the classic DOB after one step: ζ̇ = −ς (k u − B_n x2 + T̂).
#[inline]
fn dob_zeta(g: &Gains, zeta: f64, t_hat: f64, x2: f64, ku: f64, dt: f64) -> f64 {
    zeta - dt * g.dob_gain * (ku - g.damping * x2 + t_hat)
}

/// The virtual nominal subsystem (9) after one step.
#[inline]
fn nominal(g: &Gains, x1n: f64, x2n: f64, ku: f64, o: &Output, dt: f64) -> (f64, f64) {
    (x1n + dt * x2n, x2n + dt * (ku + o.t_hat + o.u_c - g.damping * x2n) / g.mass)
}

// -- DOB ------------------------------------------------------------------------------------

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DobState {
    pub zeta: f64,
}

pub fn dob_init(g: &Gains, _x1: f64, x2: f64) -> DobState {
    DobState { zeta: -g.dob_gain * g.mass * x2 }
}

#[inline(always)]
pub fn dob_output(g: &Gains, s: &DobState, _x1: f64, x2: f64) -> Output {
    let t_hat = dob_estimate(g, s.zeta, x2);
    Output::lumped(external(g, t_hat, x2), t_hat)
}

#[inline(always)]
pub fn dob_update(g: &Gains, s: &DobState, o: &Output, _x1: f64, x2: f64, u: f64, dt: f64) -> DobState {
    DobState { zeta: dob_zeta(g, s.zeta, o.t_hat, x2, g.force_coeff * u, dt) }
}

// -- SMADO: DOB + sliding-mode assist with a fixed switching gain ----------------------------

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SmadoState {
    pub zeta: f64,
    pub x1n: f64,
    pub x2n: f64,
}

pub fn smado_init(g: &Gains, x1: f64, x2: f64) -> SmadoState {
    SmadoState { zeta: -g.dob_gain * g.mass * x2, x1n: x1 + 0.0, x2n: x2 + 0.0 }
}

#[inline(always)]
pub fn smado_output(g: &Gains, s: &SmadoState, x1: f64, x2: f64) -> Output {
    let t_hat = dob_estimate(g, s.zeta, x2);
    let (sigma, ed) = sliding(g, x1, x2, s.x1n, s.x2n);
    let phi = g.smado_gain + 0.0 * sigma;
    let u_c = assist(g, phi, sigma, ed);
    let z = 0.0 * t_hat;
    Output { u_f: external(g, u_c + t_hat, x2), t_hat, u_c, sigma, phi_hat: phi, psi_hat: z,
             chi: z, tau: z, r2: z }
}

#[inline(always)]
pub fn smado_update(g: &Gains, s: &SmadoState, o: &Output, _x1: f64, x2: f64, u: f64, dt: f64) -> SmadoState {
    let ku = g.force_coeff * u;
    let (x1n, x2n) = nominal(g, s.x1n, s.x2n, ku, o, dt);
    SmadoState { zeta: dob_zeta(g, s.zeta, o.t_hat, x2, ku, dt), x1n, x2n }
}

// -- ASMADO (6)–(15) --------------------------------------------------------------------------

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AsmadoState {
    pub phi: f64,     // ϕ, auxiliary variable of (6)
    pub zeta: f64,    // ζ of (8)
    pub psi: f64,     // ψ̂ of (8)
    pub x1n: f64,     // virtual nominal subsystem (9)
    pub x2n: f64,
    pub phi_hat: f64, // φ̂ of (14)
}

pub fn asmado_init(g: &Gains, x1: f64, x2: f64) -> AsmadoState {
    let z = 0.0 * x1;
    AsmadoState { phi: x2 + 0.0, zeta: -g.dob_gain * g.mass * x2, psi: z, x1n: x1 + 0.0,
                  x2n: x2 + 0.0, phi_hat: 2.0 * g.adapt_floor + z }
}

#[inline(always)]
pub fn asmado_output(g: &Gains, s: &AsmadoState, x1: f64, x2: f64) -> Output {
    let chi = x2 - s.phi;                       // auxiliary error
    let t_hat = dob_estimate(g, s.zeta, x2);
    let r2 = t_hat.abs() + g.gamma;             // (7)
    let tau = r2 * chi_switch(g, chi);
    let (sigma, ed) = sliding(g, x1, x2, s.x1n, s.x2n);   // (10), (11)
    let u_c = assist(g, s.phi_hat, sigma, ed);  // (13)
    Output { u_f: external(g, u_c + t_hat, x2), t_hat, u_c, sigma, phi_hat: s.phi_hat,
             psi_hat: s.psi, chi, tau, r2 }     // (15)
}

#[inline(always)]
pub fn asmado_update(g: &Gains, s: &AsmadoState, o: &Output, _x1: f64, x2: f64, u: f64, dt: f64) -> AsmadoState {
    let (chi, tau, t_hat) = (o.chi, o.tau, o.t_hat);
    let abs_tau = tau.abs();
    // the powers first: little is live across their calls
    let pow_tau = abs_tau.powf(g.alpha2);
    let sig_chi = if g.alpha1 == 1.0 { chi } else { chi.abs().powf(g.alpha1) * sign(chi) };
    let ku = g.force_coeff * u;
    let sgn_chi = chi_switch(g, chi);
    // in the layer τ = r̂2 sat(χ/δ_χ), and sign(τ) is smoothed the same way
    let sgn_tau = if g.chi_boundary_layer == 0.0 { sign(tau) } else { sgn_chi };
    let sig_tau = pow_tau * sgn_tau;
    // (6)
    let phi = s.phi + dt * (ku + t_hat - g.damping * x2 + g.r1 * sig_chi + o.r2 * sgn_chi) / g.mass;
    // (8)
    let zeta = s.zeta + dt * (-g.dob_gain * (ku - g.damping * x2 + t_hat)
                              + (s.psi + g.r3) * sgn_tau + g.r4 * sig_tau);
    let psi = s.psi + dt * (abs_tau - g.psi_leak * s.psi);
    // (14), clamped to [ϱ, φ_max] (the spec's discrete-time guard)
    let abs_sigma = o.sigma.abs();
    let rate = if s.phi_hat > g.adapt_floor {
        g.adapt_gain1 * abs_sigma * sign(abs_sigma - g.adapt_threshold)
    } else {
        g.adapt_gain2 * abs_sigma
    };
    let phi_hat = clip(s.phi_hat + dt * rate, g.adapt_floor, g.phi_max);
    let (x1n, x2n) = nominal(g, s.x1n, s.x2n, ku, o, dt);   // (9)
    AsmadoState { phi, zeta, psi, x1n, x2n, phi_hat }
}

// -- ASMO: adaptive sliding-mode velocity observer -------------------------------------------

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AsmoState {
    pub v_hat: f64, // observed velocity
    pub gain: f64,  // adaptive switching gain L̂
    pub force: f64, // low-passed equivalent output injection
}

pub fn asmo_init(_g: &Gains, _x1: f64, x2: f64) -> AsmoState {
    let z = 0.0 * x2;
    AsmoState { v_hat: x2 + 0.0, gain: z, force: z }
}

#[inline(always)]
pub fn asmo_output(g: &Gains, s: &AsmoState, _x1: f64, x2: f64) -> Output {
    let err = x2 - s.v_hat;
    let inj = s.gain * sign(err) + g.asmo_c * err;
    let z = 0.0 * err;
    Output { u_f: external(g, s.force, x2), t_hat: s.force, u_c: z, sigma: z, phi_hat: s.gain,
             psi_hat: z, chi: err, tau: inj, r2: z }
}

#[inline(always)]
pub fn asmo_update(g: &Gains, s: &AsmoState, o: &Output, _x1: f64, _x2: f64, u: f64, dt: f64) -> AsmoState {
    let inj = o.tau;
    AsmoState {
        v_hat: s.v_hat + dt * (g.force_coeff * u - g.damping * s.v_hat + inj) / g.mass,
        gain: s.gain + dt * (g.asmo_gamma * o.chi.abs() - g.asmo_leak * s.gain),
        force: s.force + dt * g.dob_gain * (inj - s.force),
    }
}

// -- one interface over the four -------------------------------------------------------------

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    Dob,
    Asmo,
    Smado,
    Asmado,
}

/// The longest state of any estimator.
pub const STATE_MAX: usize = 6;

impl Kind {
    pub const ALL: [Kind; 4] = [Kind::Dob, Kind::Asmo, Kind::Smado, Kind::Asmado];

    pub fn name(self) -> &'static str {
        match self {
            Kind::Dob => "dob",
            Kind::Asmo => "asmo",
            Kind::Smado => "smado",
            Kind::Asmado => "asmado",
        }
    }

    pub fn from_name(name: &str) -> Option<Kind> {
        Kind::ALL.iter().copied().find(|k| k.name() == name)
    }

    /// Values in the state (the Python state's fields, in their order).
    pub fn state_len(self) -> usize {
        match self {
            Kind::Dob => 1,
            Kind::Asmo | Kind::Smado => 3,
            Kind::Asmado => 6,
        }
    }
}

/// A state as its values, in field order (zero beyond the kind's `state_len`).
pub type StateVec = [f64; STATE_MAX];

pub fn init(k: Kind, g: &Gains, x1: f64, x2: f64) -> StateVec {
    match k {
        Kind::Dob => { let s = dob_init(g, x1, x2); [s.zeta, 0.0, 0.0, 0.0, 0.0, 0.0] }
        Kind::Asmo => { let s = asmo_init(g, x1, x2); [s.v_hat, s.gain, s.force, 0.0, 0.0, 0.0] }
        Kind::Smado => { let s = smado_init(g, x1, x2); [s.zeta, s.x1n, s.x2n, 0.0, 0.0, 0.0] }
        Kind::Asmado => {
            let s = asmado_init(g, x1, x2);
            [s.phi, s.zeta, s.psi, s.x1n, s.x2n, s.phi_hat]
        }
    }
}

#[inline(always)] // a joint loop inlines the kind it runs (side.rs)
pub fn output(k: Kind, g: &Gains, s: &[f64], x1: f64, x2: f64) -> Output {
    match k {
        Kind::Dob => dob_output(g, &DobState { zeta: s[0] }, x1, x2),
        Kind::Asmo => asmo_output(g, &AsmoState { v_hat: s[0], gain: s[1], force: s[2] }, x1, x2),
        Kind::Smado => smado_output(g, &SmadoState { zeta: s[0], x1n: s[1], x2n: s[2] }, x1, x2),
        Kind::Asmado => asmado_output(g, &asmado_state(s), x1, x2),
    }
}

#[inline(always)]
fn asmado_state(s: &[f64]) -> AsmadoState {
    AsmadoState { phi: s[0], zeta: s[1], psi: s[2], x1n: s[3], x2n: s[4], phi_hat: s[5] }
}

#[inline(always)] // a joint loop inlines the kind it runs (side.rs)
#[allow(clippy::too_many_arguments)]
pub fn update(k: Kind, g: &Gains, s: &[f64], o: &Output, x1: f64, x2: f64, u: f64, dt: f64) -> StateVec {
    match k {
        Kind::Dob => {
            let n = dob_update(g, &DobState { zeta: s[0] }, o, x1, x2, u, dt);
            [n.zeta, 0.0, 0.0, 0.0, 0.0, 0.0]
        }
        Kind::Asmo => {
            let n = asmo_update(g, &AsmoState { v_hat: s[0], gain: s[1], force: s[2] }, o, x1, x2, u, dt);
            [n.v_hat, n.gain, n.force, 0.0, 0.0, 0.0]
        }
        Kind::Smado => {
            let n = smado_update(g, &SmadoState { zeta: s[0], x1n: s[1], x2n: s[2] }, o, x1, x2, u, dt);
            [n.zeta, n.x1n, n.x2n, 0.0, 0.0, 0.0]
        }
        Kind::Asmado => {
            let n = asmado_update(g, &asmado_state(s), o, x1, x2, u, dt);
            [n.phi, n.zeta, n.psi, n.x1n, n.x2n, n.phi_hat]
        }
    }
}

// -- N joints: columns in, rows out ------------------------------------------------------------

fn state_at(s: &[Vec<f64>], i: usize) -> StateVec {
    let mut v = [0.0; STATE_MAX];
    for (k, c) in s.iter().enumerate() {
        v[k] = at(c, i);
    }
    v
}

/// `output` of N joints: `s` the state's columns, `out` `OUTPUT_LEN` rows of `n` (row-major).
pub fn output_n(k: Kind, p: &Params, s: &[Vec<f64>], x1: &[f64], x2: &[f64], n: usize, out: &mut [f64]) {
    for i in 0..n {
        let o = output(k, &p.at(i), &state_at(s, i), at(x1, i), at(x2, i)).to_array();
        for (r, v) in o.iter().enumerate() {
            out[r * n + i] = *v;
        }
    }
}

/// `update` of N joints: `o` the output's columns (`OUTPUT_LEN`), `out` the kind's
/// `state_len` rows of `n`.
#[allow(clippy::too_many_arguments)]
pub fn update_n(k: Kind, p: &Params, s: &[Vec<f64>], o: &[Vec<f64>], x1: &[f64], x2: &[f64], u: &[f64],
                dt: f64, n: usize, out: &mut [f64]) {
    let m = k.state_len();
    for i in 0..n {
        let mut ov = [0.0; OUTPUT_LEN];
        for (r, c) in o.iter().enumerate() {
            ov[r] = at(c, i);
        }
        let new = update(k, &p.at(i), &state_at(s, i), &Output::from_array(&ov), at(x1, i), at(x2, i),
                         at(u, i), dt);
        for r in 0..m {
            out[r * n + i] = new[r];
        }
    }
}

/// `init` of N joints: the kind's `state_len` rows of `n`.
pub fn init_n(k: Kind, p: &Params, x1: &[f64], x2: &[f64], n: usize, out: &mut [f64]) {
    let m = k.state_len();
    for i in 0..n {
        let s = init(k, &p.at(i), at(x1, i), at(x2, i));
        for r in 0..m {
            out[r * n + i] = s[r];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.001;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-12 * (1.0 + b.abs())
    }

    #[test]
    fn every_estimator_starts_with_no_force() {
        let g = Gains::default();
        for k in Kind::ALL {
            let s = init(k, &g, 0.3, -2.0);
            let o = output(k, &g, &s, 0.3, -2.0);
            assert_eq!(o.u_f, 0.0, "{}", k.name());
        }
    }

    #[test]
    fn dob_moves_its_estimate_by_dob_gain_dt_of_the_error() {
        // at rest with a constant command u and no motion, T_f = −k u holds the joint still:
        // the first step moves T̂ by ς dt (T_f − T̂) = 0.1 · (−k u)
        let g = Gains::default();
        let s = dob_init(&g, 0.0, 0.0);
        let o = dob_output(&g, &s, 0.0, 0.0);
        let s1 = dob_update(&g, &s, &o, 0.0, 0.0, 0.5, DT);
        let t1 = dob_output(&g, &s1, 0.0, 0.0).t_hat;
        assert!(close(t1, -0.1 * 0.5), "{t1}");
    }

    #[test]
    fn asmado_output_by_hand() {
        // χ = x2 − ϕ = 1 − 0.5; T̂ = ζ + ς M x2 = −0.1 + 0.25; r̂2 = |T̂| + Γ; τ = r̂2 sign(χ)
        let g = Gains::default();
        let s = AsmadoState { phi: 0.5, zeta: -0.1, psi: 0.2, x1n: 0.1, x2n: 0.5, phi_hat: 0.3 };
        let o = asmado_output(&g, &s, 0.3, 1.0);
        assert!(close(o.chi, 0.5));
        assert!(close(o.t_hat, 0.15));
        assert!(close(o.r2, 0.15 + 3.8));
        assert!(close(o.tau, 3.95));
        // σ = λ (x1 − x1n) + (x2 − x2n) = 0.2 + 0.5; u_c = φ̂ sign(σ) + κ σ + (M λ − B) ė
        assert!(close(o.sigma, 0.7));
        let u_c = 0.3 + 0.7 + (0.0025 - 0.04) * 0.5;
        assert!(close(o.u_c, u_c));
        assert!(close(o.u_f, u_c + 0.15));
        assert_eq!((o.phi_hat, o.psi_hat), (0.3, 0.2));
    }

    #[test]
    fn asmado_update_by_hand() {
        let g = Gains::default();
        let s = AsmadoState { phi: 0.5, zeta: -0.1, psi: 0.2, x1n: 0.1, x2n: 0.5, phi_hat: 0.3 };
        let (x1, x2, u) = (0.3, 1.0, 0.4);
        let o = asmado_output(&g, &s, x1, x2);
        let n = asmado_update(&g, &s, &o, x1, x2, u, DT);
        // (6) with α1 = 1: ϕ̇ = (k u + T̂ − B x2 + r1 χ + r̂2 sign χ) / M
        let phi_dot = (u + 0.15 - 0.04 + 0.5 + 3.95) / 0.0025;
        assert!(close(n.phi, 0.5 + DT * phi_dot));
        // (8): ζ̇ = −ς (k u − B x2 + T̂) + (ψ̂ + r3) sign τ + r4 |τ|^α2 sign τ
        let zeta_dot = -100.0 * (u - 0.04 + 0.15) + 1.2 + 2.0 * 3.95f64.powf(0.1);
        assert!(close(n.zeta, -0.1 + DT * zeta_dot));
        assert!(close(n.psi, 0.2 + DT * (3.95 - 100.0 * 0.2)));
        // (14): φ̂ > ϱ and |σ| = 0.7 > υ: φ̂ grows at ϖ1 |σ|
        assert!(close(n.phi_hat, 0.3 + DT * 0.5 * 0.7));
        // (9)
        assert!(close(n.x1n, 0.1 + DT * 0.5));
        assert!(close(n.x2n, 0.5 + DT * (u + 0.15 + o.u_c - 0.04 * 0.5) / 0.0025));
    }

    #[test]
    fn phi_hat_is_clamped_and_grows_from_its_floor() {
        let g = Gains::default();
        let s = AsmadoState { phi: 0.0, zeta: 0.0, psi: 0.0, x1n: 0.0, x2n: 0.0, phi_hat: 0.499999 };
        let o = asmado_output(&g, &s, 50.0, 0.0);        // |σ| = 50 ≫ υ
        assert_eq!(asmado_update(&g, &s, &o, 50.0, 0.0, 0.0, DT).phi_hat, g.phi_max);
        let low = AsmadoState { phi_hat: g.adapt_floor, ..s };
        let o = asmado_output(&g, &low, 0.1, 0.0);       // at the floor: ϖ2 |σ|
        let up = asmado_update(&g, &low, &o, 0.1, 0.0, 0.0, DT).phi_hat;
        assert!(close(up, g.adapt_floor + DT * 0.5 * 0.1));
    }

    #[test]
    fn smado_switches_with_its_fixed_gain() {
        let g = Gains::default();
        let s = SmadoState { zeta: 0.0, x1n: 0.0, x2n: 0.0 };
        let o = smado_output(&g, &s, -0.01, 0.0);
        assert_eq!(o.phi_hat, 0.014);
        assert!(close(o.u_c, -0.014 - 0.01));
    }

    #[test]
    fn boundary_layer_and_dead_zone() {
        let g = Gains { boundary_layer: 0.1, sigma_dead_zone: 0.05, ..Gains::default() };
        let s = SmadoState { zeta: 0.0, x1n: 0.0, x2n: 0.0 };
        // σ_raw = 0.03 inside the dead zone: σ = 0, u_c = 0
        assert_eq!(smado_output(&g, &s, 0.03, 0.0).sigma, 0.0);
        // σ_raw = 0.1: σ = 0.05, sat(σ/δ) = 0.5
        let o = smado_output(&g, &s, 0.1, 0.0);
        assert!(close(o.sigma, 0.05));
        assert!(close(o.u_c, 0.014 * 0.5 + 0.05));
    }

    #[test]
    fn coulomb_is_added_back_ramped() {
        let g = Gains { coulomb: 0.2, coulomb_band: 2.0, ..Gains::default() };
        let s = dob_init(&g, 0.0, 1.0);
        assert!(close(dob_output(&g, &s, 0.0, 1.0).u_f, 0.1));
    }

    #[test]
    fn asmo_injection_and_its_low_pass() {
        let g = Gains::default();
        let s = AsmoState { v_hat: 0.0, gain: 0.5, force: 0.0 };
        let o = asmo_output(&g, &s, 0.0, 0.2);
        assert!(close(o.chi, 0.2));
        assert!(close(o.tau, 0.5 + 0.2));
        let n = asmo_update(&g, &s, &o, 0.0, 0.2, 0.0, DT);
        assert!(close(n.force, DT * 100.0 * 0.7));
        assert!(close(n.gain, 0.5 + DT * (20.0 * 0.2 - 10.0 * 0.5)));
    }

    #[test]
    fn n_joints_are_each_joint_alone() {
        let base = Gains::default();
        let mut cols: Vec<Vec<f64>> = Params::uniform(&base, 1).cols;
        cols[0] = vec![0.002, 0.0025, 0.003];            // mass differs per joint
        cols[6] = vec![3.8, 3.9, 4.0];
        let p = Params::from_columns(cols).unwrap();
        let x1 = [0.1, -0.2, 0.3];
        let x2 = [1.0, 0.0, -1.0];
        for k in Kind::ALL {
            let m = k.state_len();
            let mut s = vec![0.0; m * 3];
            init_n(k, &p, &x1, &x2, 3, &mut s);
            let cols: Vec<Vec<f64>> = (0..m).map(|r| s[r * 3..(r + 1) * 3].to_vec()).collect();
            let mut o = vec![0.0; OUTPUT_LEN * 3];
            output_n(k, &p, &cols, &x1, &[2.0], 3, &mut o);
            for i in 0..3 {
                let g = p.at(i);
                let one = output(k, &g, &init(k, &g, x1[i], x2[i]), x1[i], 2.0);
                assert_eq!(one.u_f, o[i], "{} joint {i}", k.name());
                assert_eq!(one.sigma, o[3 * 3 + i]);
            }
        }
    }

    #[test]
    fn columns_must_agree() {
        assert_eq!(joints_of([1, 3, 3]), Ok(3));
        assert!(joints_of([2, 3]).is_err());
        let mut cols = Params::uniform(&Gains::default(), 1).cols;
        cols[3] = vec![];
        assert!(Params::from_columns(cols).is_err());
    }
}
