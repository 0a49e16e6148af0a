//! Paper Algorithm 1: every tensor stored in full (K^d entries). The reference for the TT
//! controller; refuses d > 7 and anything over a memory limit.

use super::{ControlError, Controller, Kinematics, Motion, Step};
use crate::spectral::{CosineBasis, lambda_dense};

/// The dense ergodic controller.
#[derive(Debug, Clone)]
pub struct DenseController {
    kin: Kinematics,
    sizes: Vec<usize>,
    what: Vec<f64>,
    lambda: Vec<f64>,
    w: Vec<f64>,
    diff: Vec<f64>,
    buf: Vec<f64>,
    metric: f64,
}

/// Largest d the dense controller accepts.
pub const DENSE_MAX_DIM: usize = 7;

impl DenseController {
    /// A controller from the dense reference coefficients `what` (C order, basis sizes),
    /// refusing more than `limit_bytes` of tensors in total.
    pub fn new(
        motion: Motion,
        basis: &CosineBasis,
        what: Vec<f64>,
        limit_bytes: u128,
    ) -> Result<Self, ControlError> {
        let d = basis.dim();
        if d > DENSE_MAX_DIM {
            return Err(ControlError::TooManyDimensions {
                d,
                max: DENSE_MAX_DIM,
            });
        }
        if motion.domain.dim() != d {
            return Err(ControlError::Dimension {
                expected: d,
                got: motion.domain.dim(),
            });
        }
        let sizes = basis.sizes().to_vec();
        let total: u128 = sizes.iter().map(|&k| k as u128).product();
        // what, lambda, w, diff and one buffer
        let needed = total * 8 * 5;
        if needed > limit_bytes {
            return Err(ControlError::Spectral(
                crate::spectral::SpectralError::TooLarge {
                    what: "dense controller",
                    needed,
                    limit: limit_bytes,
                },
            ));
        }
        let total = total as usize;
        if what.len() != total {
            return Err(ControlError::Dimension {
                expected: total,
                got: what.len(),
            });
        }
        Ok(Self {
            kin: Kinematics::new(motion, &sizes),
            lambda: lambda_dense(&sizes),
            w: vec![0.0; total],
            diff: vec![0.0; total],
            buf: vec![0.0; total],
            sizes,
            what,
            metric: f64::NAN,
        })
    }

    /// Continues `old`'s exploration on this controller's reference, as
    /// [`super::TtController::take_history`] does: W(t), the time and the velocity move over.
    pub fn take_history(&mut self, old: &mut DenseController) -> Result<(), ControlError> {
        if old.sizes != self.sizes || old.kin.motion != self.kin.motion {
            return Err(ControlError::Setting {
                field: "reference",
                value: self.sizes.len() as f64,
                why: "a new reference keeps the session's basis and motion",
            });
        }
        std::mem::swap(&mut self.kin, &mut old.kin);
        std::mem::swap(&mut self.w, &mut old.w);
        self.metric = if self.kin.steps() == 0 {
            f64::NAN
        } else {
            self.w
                .iter()
                .zip(self.what.iter().zip(&self.lambda))
                .map(|(w, (wh, l))| l * (w - wh) * (w - wh))
                .sum()
        };
        Ok(())
    }

    /// W-hat, C order.
    pub fn what(&self) -> &[f64] {
        &self.what
    }

    /// The running average W(t), C order.
    pub fn w(&self) -> &[f64] {
        &self.w
    }
}

impl Controller for DenseController {
    fn dim(&self) -> usize {
        self.sizes.len()
    }

    fn step_moving(&mut self, x: &[f64], v: Option<&[f64]>) -> Result<Step<'_>, ControlError> {
        let alpha = self.kin.observe(x, v)?;
        // Phi(y) as a full tensor in buf, expanded one mode at a time in place.
        let mut len = 1;
        self.buf[0] = 1.0;
        for phi in &self.kin.phi {
            let k = phi.len();
            for p in (0..len).rev() {
                let v = self.buf[p];
                for kk in (0..k).rev() {
                    self.buf[p * k + kk] = v * phi[kk];
                }
            }
            len *= k;
        }
        let mut metric = 0.0;
        for (((w, phi), (wh, l)), diff) in self
            .w
            .iter_mut()
            .zip(&self.buf)
            .zip(self.what.iter().zip(&self.lambda))
            .zip(self.diff.iter_mut())
        {
            *w = (1.0 - alpha) * *w + alpha * phi;
            let e = *w - wh;
            *diff = l * e;
            metric += *diff * e;
        }
        self.metric = metric;
        let d = self.sizes.len();
        for i in 0..d {
            self.kin.b[i] = contract_all(
                &self.diff,
                &self.sizes,
                |j| {
                    if j == i {
                        &self.kin.dphi[j]
                    } else {
                        &self.kin.phi[j]
                    }
                },
                &mut self.buf,
            );
        }
        Ok(self.kin.command(metric))
    }

    fn time(&self) -> f64 {
        self.kin.time()
    }

    fn metric(&self) -> f64 {
        self.metric
    }

    fn reset(&mut self) {
        self.kin.reset();
        self.w.iter_mut().for_each(|v| *v = 0.0);
        self.metric = f64::NAN;
    }

    fn w_ranks(&self) -> Vec<usize> {
        Vec::new()
    }
}

/// sum_k T_k prod_j v_j[k_j], contracting the last mode first; `buf` holds the partial
/// results in place (entry p is written only after the row that holds it has been read).
fn contract_all<'a>(
    t: &[f64],
    sizes: &[usize],
    v: impl Fn(usize) -> &'a [f64],
    buf: &mut [f64],
) -> f64 {
    let d = sizes.len();
    let mut len: usize = sizes.iter().product();
    for j in (0..d).rev() {
        let n = sizes[j];
        let vj = v(j);
        len /= n;
        for p in 0..len {
            let row = if j == d - 1 {
                &t[p * n..(p + 1) * n]
            } else {
                &buf[p * n..(p + 1) * n]
            };
            let s: f64 = row.iter().zip(vj).map(|(a, b)| a * b).sum();
            buf[p] = s;
        }
    }
    buf[0]
}
