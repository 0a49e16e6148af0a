//! The Rerun side of the views: each frame logged as entities (built with the `rerun`
//! feature only).

use std::collections::HashMap;

use ergodic_engine::spectral::lambda_power_tt;
use ergodic_engine::tt::TensorTrain;

use super::{COVERAGE_PX, Frame, PATH_EVERY, PATH_POINTS, coverage_pairs};
use crate::coverage::{colorize, marginal_coefficients, marginal_grid};

struct SessionView {
    dt: f64,
    /// Lambda^(-1/2), to turn Y(t) back into W(t).
    inv_half: Option<TensorTrain>,
    /// Per pair: the reference's grid and its maximum (the shared colour scale).
    reference: Vec<((usize, usize), f64)>,
    path: Vec<[f32; 3]>,
}

/// Turns frames into Rerun entities.
pub struct Views {
    rec: rerun::RecordingStream,
    sessions: HashMap<String, SessionView>,
}

fn xyz(p: &[f64]) -> [f32; 3] {
    let g = |i: usize| p.get(i).copied().unwrap_or(0.0) as f32;
    [g(0), g(1), g(2)]
}

impl Views {
    /// Views logging to `rec`.
    pub fn new(rec: rerun::RecordingStream) -> Self {
        Self {
            rec,
            sessions: HashMap::new(),
        }
    }

    fn at(&self, index: u64, steps: u64, dt: f64) {
        self.rec.set_time_sequence("step", index as i64);
        self.rec.set_duration_secs("time", steps as f64 * dt);
    }

    fn image(&self, path: &str, grid: &[f64], max: f64) {
        let rgb = colorize(grid, max);
        let px = COVERAGE_PX as u32;
        if let Err(e) = self.rec.log(path, &rerun::Image::from_rgb24(rgb, [px, px])) {
            tracing::debug!("rerun: {e}");
        }
    }

    fn grid(coeffs: &TensorTrain, (i, j): (usize, usize)) -> Option<Vec<f64>> {
        let shape = coeffs.shape();
        let m = marginal_coefficients(coeffs, i, j).ok()?;
        Some(marginal_grid(&m, shape[i], shape[j], COVERAGE_PX))
    }

    /// Logs one frame; failures are logged at debug level and skipped.
    pub fn log(&mut self, frame: Frame) {
        let r = match frame {
            Frame::Session { session, dt, what } => {
                let d = what.ndim();
                let inv_half = lambda_power_tt(&what.shape(), -0.5, 1e-6, 64)
                    .ok()
                    .map(|(t, _)| t);
                let mut reference = Vec::new();
                self.at(0, 0, dt);
                for pair in coverage_pairs(d) {
                    if let Some(g) = Self::grid(&what, pair) {
                        let max = g.iter().copied().fold(0.0, f64::max);
                        self.image(
                            &format!(
                                "sessions/{session}/coverage/{}_{}/reference",
                                pair.0, pair.1
                            ),
                            &g,
                            max,
                        );
                        reference.push((pair, max));
                    }
                }
                self.sessions.insert(
                    session,
                    SessionView {
                        dt,
                        inv_half,
                        reference,
                        path: Vec::new(),
                    },
                );
                Ok(())
            }
            Frame::Step {
                session,
                index,
                steps,
                point,
                next,
                metric,
                compute_us,
                w_rank,
            } => {
                let Some(v) = self.sessions.get_mut(&session) else {
                    return;
                };
                if v.path.len() >= PATH_POINTS {
                    v.path.drain(..PATH_POINTS / 2);
                }
                v.path.push(xyz(&point));
                let dt = v.dt;
                let strip =
                    (index % PATH_EVERY == 0).then(|| rerun::LineStrips3D::new([v.path.clone()]));
                self.at(index, steps, dt);
                let base = format!("sessions/{session}");
                strip
                    .map_or(Ok(()), |s| self.rec.log(format!("{base}/path"), &s))
                    .and_then(|_| {
                        self.rec.log(
                            format!("{base}/state"),
                            &rerun::Points3D::new([xyz(&point)]),
                        )
                    })
                    .and_then(|_| {
                        self.rec.log(
                            format!("{base}/desired"),
                            &rerun::Points3D::new([xyz(&next)]),
                        )
                    })
                    .and_then(|_| {
                        if metric.is_finite() {
                            self.rec
                                .log(format!("{base}/metric"), &rerun::Scalars::single(metric))
                        } else {
                            Ok(())
                        }
                    })
                    .and_then(|_| {
                        self.rec.log(
                            format!("{base}/compute_us"),
                            &rerun::Scalars::single(compute_us as f64),
                        )
                    })
                    .and_then(|_| {
                        self.rec.log(
                            format!("{base}/w_rank"),
                            &rerun::Scalars::single(w_rank as f64),
                        )
                    })
            }
            Frame::Coverage {
                session,
                index,
                steps,
                y,
            } => {
                let Some(v) = self.sessions.get(&session) else {
                    return;
                };
                let Some(w) = v.inv_half.as_ref().and_then(|h| h.hadamard(&y).ok()) else {
                    return;
                };
                self.at(index, steps, v.dt);
                for &(pair, max) in &v.reference {
                    if let Some(g) = Self::grid(&w, pair) {
                        self.image(
                            &format!(
                                "sessions/{session}/coverage/{}_{}/trajectory",
                                pair.0, pair.1
                            ),
                            &g,
                            max,
                        );
                    }
                }
                Ok(())
            }
            Frame::Reset { session, index } => {
                if let Some(v) = self.sessions.get_mut(&session) {
                    v.path.clear();
                    let dt = v.dt;
                    self.at(index, 0, dt);
                    self.rec.log(
                        format!("sessions/{session}/path"),
                        &rerun::LineStrips3D::new(Vec::<Vec<[f32; 3]>>::new()),
                    )
                } else {
                    Ok(())
                }
            }
        };
        if let Err(e) = r {
            tracing::debug!("rerun: {e}");
        }
    }

    /// Flushes the stream.
    pub fn finish(self) {
        if let Err(e) = self.rec.flush_blocking() {
            tracing::warn!("rerun flush: {e}");
        }
    }
}
