//! Batch encoding (SPEC §2) of a whole sequence with the exact solver.

use crate::csv::Activation;
use crate::dictionary::Dictionary;
use crate::error::{Error, Result};
use stprim_core::solver::{solve, Certificate, Outcome, Problem, Settings, Workspace};
use stprim_core::Real;

/// Calls the allocation-free solver with a workspace allocated for
/// `problem`: the host's way to use it. `activations` needs
/// `problem.activation_len()` entries.
pub fn solve_allocated<T: Real>(
    problem: &Problem<'_, T>,
    settings: &Settings<T>,
    activations: &mut [T],
) -> Certificate<T> {
    let len = problem.workspace_len();
    let mut reals = vec![T::ZERO; len.reals];
    let mut indices = vec![0; len.indices];
    solve(
        problem,
        settings,
        activations,
        Workspace {
            reals: &mut reals,
            indices: &mut indices,
        },
    )
}

/// Activations of a sequence and what the solver certifies about them.
#[derive(Debug, Clone)]
pub struct Encoding {
    /// `a_p(s)` in the layout of `Primitives::activation_index`.
    pub activations: Vec<f64>,
    /// The solver's certificate.
    pub certificate: Certificate<f64>,
    /// Frames encoded.
    pub frames: usize,
}

impl Encoding {
    /// The nonzero activations as `(primitive, onset, strength)`.
    pub fn nonzero(&self, dict: &Dictionary) -> Vec<Activation> {
        let prims = dict.primitives();
        let mut out = Vec::new();
        let mut k = 0;
        for p in 0..prims.count() {
            let first = prims.first_onset(p);
            for j in 0..prims.onsets(p, self.frames) {
                let a = self.activations[k];
                if a != 0.0 {
                    out.push(Activation {
                        primitive: p,
                        onset: first + j as isize,
                        strength: a,
                    });
                }
                k += 1;
            }
        }
        out
    }
}

/// Solves the activation problem for `frames` (`L · D` values) with the
/// default settings.
pub fn encode(
    dict: &Dictionary,
    frames: &[f64],
    mask: Option<&[bool]>,
    delta: f64,
) -> Result<Encoding> {
    encode_with(dict, frames, mask, delta, &Settings::default())
}

/// As [`encode`], with explicit solver settings.
pub fn encode_with(
    dict: &Dictionary,
    frames: &[f64],
    mask: Option<&[bool]>,
    delta: f64,
    settings: &Settings<f64>,
) -> Result<Encoding> {
    let problem = Problem {
        primitives: dict.primitives(),
        frames,
        mask,
        delta,
    };
    problem
        .validate()
        .map_err(|e| Error::new(format!("cannot encode: {e}")))?;
    let mut activations = vec![0.0; problem.activation_len()];
    let certificate = solve_allocated(&problem, settings, &mut activations);
    if let Outcome::BadInput(e) = certificate.outcome {
        return Err(Error::new(format!("cannot encode: {e}")));
    }
    Ok(Encoding {
        activations,
        certificate,
        frames: problem.frame_count(),
    })
}
