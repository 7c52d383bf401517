//! First-order low-pass filter, section 6.1, in the exact discretisation (45) so that a
//! variable sample period keeps the cut-off fixed; used for the body rates (46)-(48).

use nalgebra::Vector3;
use std::f64::consts::PI;

/// `Y(s) = a / (s + a) U(s)` sampled with a piecewise-constant input.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lpf {
    /// `a`, rad/s.
    a_radps: f64,
    /// `(t, y)` of the last accepted sample.
    state: Option<(f64, f64)>,
}

impl Lpf {
    /// A filter with cut-off `a = 2 pi cutoff_hz`.
    pub fn new(cutoff_hz: f64) -> Self {
        Self {
            a_radps: 2.0 * PI * cutoff_hz,
            state: None,
        }
    }

    /// Eq. (45): `y(t + T) = e^{-aT} y(t) + (1 - e^{-aT}) u`, the exact solution of (44)
    /// over a sample period `T` of any length, taking the new sample `u` as the input over
    /// the interval since the previous sample (no extra sample of lag). The first sample
    /// initialises `y = u`. Non-finite inputs and non-increasing times are ignored (the
    /// output is unchanged), so NaN never reaches `y`; before any valid sample the output is
    /// NaN.
    pub fn update(&mut self, t_s: f64, u: f64) -> f64 {
        if !t_s.is_finite() || !u.is_finite() {
            return self.output().unwrap_or(f64::NAN);
        }
        match self.state {
            None => {
                self.state = Some((t_s, u));
                u
            }
            Some((t0, y0)) => {
                let dt = t_s - t0;
                if dt <= 0.0 {
                    return y0;
                }
                let e = (-self.a_radps * dt).exp();
                let y = e * y0 + (1.0 - e) * u;
                self.state = Some((t_s, y));
                y
            }
        }
    }

    /// The current output, `None` before the first sample.
    pub fn output(&self) -> Option<f64> {
        self.state.map(|(_, y)| y)
    }

    /// Forgets the state; the next sample re-initialises the output.
    pub fn reset(&mut self) {
        self.state = None;
    }
}

/// Three independent [`Lpf`]s: `p_hat, q_hat, r_hat = LPF(y_gyro)`, eqs. (46)-(48).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lpf3 {
    axes: [Lpf; 3],
}

impl Lpf3 {
    /// Three filters of cut-off `cutoff_hz`, Hz.
    pub fn new(cutoff_hz: f64) -> Self {
        Self {
            axes: [Lpf::new(cutoff_hz); 3],
        }
    }

    /// Filters one sample; a sample with any non-finite component is ignored as a whole.
    pub fn update(&mut self, t_s: f64, u: &Vector3<f64>) -> Option<Vector3<f64>> {
        if u.iter().all(|v| v.is_finite()) && t_s.is_finite() {
            for (lpf, &v) in self.axes.iter_mut().zip(u.iter()) {
                lpf.update(t_s, v);
            }
        }
        self.output()
    }

    /// The filtered vector, `None` until every axis has had a sample.
    pub fn output(&self) -> Option<Vector3<f64>> {
        Some(Vector3::new(
            self.axes[0].output()?,
            self.axes[1].output()?,
            self.axes[2].output()?,
        ))
    }
}
