//! Adam (Kingma and Ba 2015) on CPU parameter vectors. The geometry fit's parameters are a few
//! hundred floats (K parts x 22), so the update runs on the CPU beside the GPU's gradients.
//! Owns only optimizer state; never touches the GPU.

/// A shape mismatch between parameters, gradients and state.
#[derive(Debug, Clone, PartialEq)]
pub struct OptimError(pub String);

impl std::fmt::Display for OptimError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "optimizer: {}", self.0)
    }
}

impl std::error::Error for OptimError {}

#[derive(Clone, Debug)]
pub struct Adam {
    pub lr: f32,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
    step: u32,
    m: Vec<f32>,
    v: Vec<f32>,
}

impl Adam {
    /// Adam for `len` parameters with the paper's defaults (betas 0.9 / 0.999, eps 1e-8).
    pub fn new(len: usize, lr: f32) -> Adam {
        Adam {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            step: 0,
            m: vec![0.0; len],
            v: vec![0.0; len],
        }
    }

    /// Adam with saved state (a resumed training run): `step` steps taken, moments `m`, `v`.
    pub fn from_state(lr: f32, step: u32, m: Vec<f32>, v: Vec<f32>) -> Result<Adam, OptimError> {
        if m.len() != v.len() {
            return Err(OptimError(format!(
                "{} first and {} second moments",
                m.len(),
                v.len()
            )));
        }
        Ok(Adam {
            step,
            m,
            v,
            ..Adam::new(0, lr)
        })
    }

    /// (steps, first moments, second moments), for a checkpoint.
    pub fn state(&self) -> (u32, &[f32], &[f32]) {
        (self.step, &self.m, &self.v)
    }

    /// Steps taken so far.
    pub fn steps(&self) -> u32 {
        self.step
    }

    /// One update of `params` by `grads`, with bias correction. Non-finite gradients are
    /// refused rather than written into the moments, where they would stay forever.
    pub fn step(&mut self, params: &mut [f32], grads: &[f32]) -> Result<(), OptimError> {
        if params.len() != self.m.len() || grads.len() != self.m.len() {
            return Err(OptimError(format!(
                "{} parameters and {} gradients for an optimizer of {}",
                params.len(),
                grads.len(),
                self.m.len()
            )));
        }
        if let Some(i) = grads.iter().position(|g| !g.is_finite()) {
            return Err(OptimError(format!("gradient {i} is {}", grads[i])));
        }
        self.step += 1;
        let c1 = 1.0 - (self.beta1 as f64).powi(self.step as i32);
        let c2 = 1.0 - (self.beta2 as f64).powi(self.step as i32);
        for ((p, &g), (m, v)) in params
            .iter_mut()
            .zip(grads)
            .zip(self.m.iter_mut().zip(self.v.iter_mut()))
        {
            *m = self.beta1 * *m + (1.0 - self.beta1) * g;
            *v = self.beta2 * *v + (1.0 - self.beta2) * g * g;
            let m_hat = *m as f64 / c1;
            let v_hat = *v as f64 / c2;
            *p -= (self.lr as f64 * m_hat / (v_hat.sqrt() + self.eps as f64)) as f32;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adam_minimizes_a_quadratic() {
        // f(x) = sum_i c_i (x_i - t_i)^2 with badly scaled c: Adam's per-coordinate scaling
        // must still bring every coordinate to its target.
        let c = [1.0f32, 100.0, 0.01, 5.0];
        let t = [1.0f32, -2.0, 0.5, 3.0];
        let mut x = vec![0.0f32; 4];
        let mut adam = Adam::new(4, 0.05);
        for _ in 0..3000 {
            let g: Vec<f32> = (0..4).map(|i| 2.0 * c[i] * (x[i] - t[i])).collect();
            adam.step(&mut x, &g).expect("shapes agree");
        }
        for i in 0..4 {
            assert!((x[i] - t[i]).abs() < 1e-2, "x[{i}] = {} want {}", x[i], t[i]);
        }
        assert_eq!(adam.steps(), 3000);
        assert!(adam.step(&mut x, &[0.0; 3]).is_err());
        assert!(adam.step(&mut x, &[f32::NAN, 0.0, 0.0, 0.0]).is_err());
    }
}
