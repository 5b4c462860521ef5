//! References `r(t)`: what the outputs should track.
//!
//! Three kinds cover the uses: expressions of `t` (the paper's sinusoids and the car's piecewise
//! path written with `if(t < 5, ..., ...)`), a constant setpoint (what a `reference` topic
//! message sets and holds), and a time-stamped trajectory with linear interpolation. The NR law
//! needs `r(t + T)`, so every kind can be evaluated at any time; outside a trajectory's span the
//! end values are held. Evaluation never allocates.

use crate::expr::{ExprError, Program};

/// How a [`Reference::Trajectory`] is interpolated between samples.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Interpolation {
    /// Piecewise linear.
    Linear,
    /// Zero-order hold of the previous sample.
    Hold,
}

/// Errors building a reference.
#[derive(Debug, thiserror::Error)]
pub enum ReferenceError {
    /// A reference expression did not compile.
    #[error(transparent)]
    Expr(#[from] ExprError),
    /// Trajectory data is inconsistent.
    #[error("trajectory: {0}")]
    Trajectory(String),
}

/// A reference signal of dimension k.
#[derive(Clone, Debug)]
pub enum Reference {
    /// `r_i(t)` given by expressions of the single variable `t` (boxed: a program is ten
    /// times the size of the other variants).
    Expr(Box<Program>),
    /// Constant setpoint.
    Setpoint(Vec<f64>),
    /// Samples `values[i*k..(i+1)*k]` at strictly increasing `times[i]`.
    Trajectory {
        /// Sample times (s), strictly increasing.
        times: Vec<f64>,
        /// Row-major samples, k per time.
        values: Vec<f64>,
        /// Dimension k.
        dim: usize,
        /// Interpolation mode.
        interpolation: Interpolation,
    },
}

impl Reference {
    /// Compile expressions of `t`.
    pub fn from_exprs(sources: &[String]) -> Result<Self, ReferenceError> {
        let srcs: Vec<&str> = sources.iter().map(String::as_str).collect();
        Ok(Reference::Expr(Box::new(Program::compile(
            &srcs,
            &["t"],
            &[],
        )?)))
    }

    /// A trajectory; checks lengths, monotone times and finiteness.
    pub fn trajectory(
        times: Vec<f64>,
        values: Vec<f64>,
        dim: usize,
        interpolation: Interpolation,
    ) -> Result<Self, ReferenceError> {
        if times.is_empty() || dim == 0 || values.len() != times.len() * dim {
            return Err(ReferenceError::Trajectory(format!(
                "{} times and {} values do not make samples of dimension {dim}",
                times.len(),
                values.len()
            )));
        }
        if !times.windows(2).all(|w| w[1] > w[0]) {
            return Err(ReferenceError::Trajectory(
                "times must be strictly increasing".into(),
            ));
        }
        if !times.iter().chain(&values).all(|v| v.is_finite()) {
            return Err(ReferenceError::Trajectory("non-finite sample".into()));
        }
        Ok(Reference::Trajectory {
            times,
            values,
            dim,
            interpolation,
        })
    }

    /// Dimension k.
    pub fn dim(&self) -> usize {
        match self {
            Reference::Expr(p) => p.n_outputs(),
            Reference::Setpoint(v) => v.len(),
            Reference::Trajectory { dim, .. } => *dim,
        }
    }

    /// `out = r(t)`.
    pub fn eval(&self, t: f64, out: &mut [f64]) {
        match self {
            Reference::Expr(p) => p.eval(&[t], out),
            Reference::Setpoint(v) => out.copy_from_slice(v),
            Reference::Trajectory {
                times,
                values,
                dim,
                interpolation,
            } => {
                let k = *dim;
                let last = times.len() - 1;
                if t <= times[0] {
                    out.copy_from_slice(&values[..k]);
                    return;
                }
                if t >= times[last] {
                    out.copy_from_slice(&values[last * k..]);
                    return;
                }
                // first index with times[i] > t; t is strictly inside so 1 <= i <= last
                let i = times.partition_point(|&s| s <= t);
                let (t0, t1) = (times[i - 1], times[i]);
                let a = &values[(i - 1) * k..i * k];
                let b = &values[i * k..(i + 1) * k];
                match interpolation {
                    Interpolation::Hold => out.copy_from_slice(a),
                    Interpolation::Linear => {
                        let w = (t - t0) / (t1 - t0);
                        for j in 0..k {
                            out[j] = a[j] + w * (b[j] - a[j]);
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn car_piecewise_reference() {
        let r = Reference::from_exprs(&[
            "if(t < 5, -0.0001*t^3 + 0.25*t, 5*sin(0.05*t))".into(),
            "if(t < 5, 0.0475*t^3 - 0.3601*t^2 + 0.3*t + 3, 3*sin(0.1*t))".into(),
        ])
        .unwrap();
        let mut out = [0.0; 2];
        r.eval(0.0, &mut out);
        assert_eq!(out, [0.0, 3.0]);
        r.eval(10.0, &mut out);
        assert!((out[0] - 5.0 * 0.5f64.sin()).abs() < 1e-15);
        assert!((out[1] - 3.0 * 1f64.sin()).abs() < 1e-15);
    }

    #[test]
    fn trajectory_interpolates_and_holds_ends() {
        let r = Reference::trajectory(
            vec![0.0, 1.0, 3.0],
            vec![0.0, 10.0, 2.0, 20.0, 6.0, 0.0],
            2,
            Interpolation::Linear,
        )
        .unwrap();
        let mut out = [0.0; 2];
        r.eval(-1.0, &mut out);
        assert_eq!(out, [0.0, 10.0]);
        r.eval(0.5, &mut out);
        assert_eq!(out, [1.0, 15.0]);
        r.eval(2.0, &mut out);
        assert_eq!(out, [4.0, 10.0]);
        r.eval(9.0, &mut out);
        assert_eq!(out, [6.0, 0.0]);
        let h =
            Reference::trajectory(vec![0.0, 1.0], vec![1.0, 2.0], 1, Interpolation::Hold).unwrap();
        let mut o = [0.0];
        h.eval(0.99, &mut o);
        assert_eq!(o, [1.0]);
        assert!(
            Reference::trajectory(vec![0.0, 0.0], vec![1.0, 2.0], 1, Interpolation::Hold).is_err()
        );
        assert!(Reference::trajectory(vec![0.0], vec![1.0, 2.0], 1, Interpolation::Hold).is_err());
    }
}
