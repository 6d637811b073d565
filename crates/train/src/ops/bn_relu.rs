//! Batch norm with the batch's own statistics fused with the ReLU that follows it in every
//! MiLSD layer, forward and backward, on NCHW `f32` slices: two passes over the activation
//! each way, planes in parallel, per-channel sums in f64 added in image order (so a run
//! is reproducible however the threads shared the work). The per-plane loops are compiled
//! for AVX2 and AVX-512 too and chosen at run time (`multiversion`): the same operations in
//! the same order, so the same bits on every machine.
//!
//! Forward, per channel with `n = B·H·W`: `μ = Σx/n`, `σ² = Σx²/n − μ²` (biased, as burn's
//! `batch_norm_train` returns for the running statistics), `a = γ/√(σ²+ε)`, `b = β − μ·a`,
//! `y = max(0, a·x + b)`. Backward with `x̂ = (x−μ)/√(σ²+ε)` and `g = dy` where `a·x + b > 0`
//! (else 0): `dβ = Σg`, `dγ = Σg·x̂`, `dx = a·(g − dβ/n − x̂·dγ/n)`.

use super::zeros;
use multiversion::multiversion;
use rayon::prelude::*;

/// The layout of an activation `[batch, channels, plane]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Planes {
    /// Images.
    pub batch: usize,
    /// Channels.
    pub channels: usize,
    /// Elements per channel plane (`H·W`).
    pub plane: usize,
}

impl Planes {
    fn count(&self) -> f64 {
        (self.batch * self.plane) as f64
    }
    /// Sums `f(channel, plane)` per channel: planes in parallel, then in image order.
    fn per_channel(&self, f: impl Fn(usize, usize) -> (f64, f64) + Sync) -> Vec<(f64, f64)> {
        let parts: Vec<(f64, f64)> =
            (0..self.batch * self.channels).into_par_iter().map(|i| f(i % self.channels, i)).collect();
        let mut sums = vec![(0.0, 0.0); self.channels];
        for (i, (a, b)) in parts.into_iter().enumerate() {
            sums[i % self.channels].0 += a;
            sums[i % self.channels].1 += b;
        }
        sums
    }
}

/// `(Σ a_i, Σ b_i)` over a plane for `(a_i, b_i) = f(i)`: sixteen lanes of f32 over blocks
/// of 256 elements, each block's lanes then added into f64 (converting every element to
/// f64 took a tenth of the training step; a block's f32 sum of 16 terms per lane keeps
/// about six significant digits before it meets the f64 total).
#[multiversion(targets = "simd")]
fn sums(n: usize, f: impl Fn(usize) -> (f32, f32)) -> (f64, f64) {
    const LANES: usize = 16;
    const BLOCK: usize = 16 * LANES;
    let (mut s, mut q) = (0.0f64, 0.0f64);
    for base in (0..n - n % BLOCK).step_by(BLOCK) {
        let (mut bs, mut bq) = ([0.0f32; LANES], [0.0f32; LANES]);
        for row in (base..base + BLOCK).step_by(LANES) {
            for l in 0..LANES {
                let (a, b) = f(row + l);
                bs[l] += a;
                bq[l] += b;
            }
        }
        s += bs.iter().map(|&v| v as f64).sum::<f64>();
        q += bq.iter().map(|&v| v as f64).sum::<f64>();
    }
    for i in n - n % BLOCK..n {
        let (a, b) = f(i);
        s += a as f64;
        q += b as f64;
    }
    (s, q)
}

/// Per-channel batch statistics and the affine map they give.
#[derive(Debug, Clone, PartialEq)]
pub struct Stats {
    /// Batch mean per channel.
    pub mean: Vec<f32>,
    /// Biased batch variance per channel.
    pub var: Vec<f32>,
}

impl Stats {
    /// `(a, b)` of channel `c`: `a = γ/√(σ²+ε)`, `b = β − μ·a`, and `1/√(σ²+ε)`.
    fn affine(&self, c: usize, gamma: &[f32], beta: &[f32], eps: f64) -> (f32, f32, f32) {
        let inv = (1.0 / (self.var[c] as f64 + eps).sqrt()) as f32;
        let a = gamma[c] * inv;
        (a, beta[c] - self.mean[c] * a, inv)
    }
}

/// The forward pass: `(y, statistics)`.
pub fn forward(p: &Planes, x: &[f32], gamma: &[f32], beta: &[f32], eps: f64) -> (Vec<f32>, Stats) {
    let plane = |i: usize| &x[i * p.plane..(i + 1) * p.plane];
    let sums = p.per_channel(|_, i| {
        let v = plane(i);
        sums(v.len(), |j| (v[j], v[j] * v[j]))
    });
    let (mean, var) = sums
        .iter()
        .map(|&(s, q)| {
            let m = s / p.count();
            (m as f32, (q / p.count() - m * m).max(0.0) as f32)
        })
        .unzip();
    let stats = Stats { mean, var };
    let mut y = zeros(x.len());
    y.par_chunks_mut(p.plane).enumerate().for_each(|(i, y)| {
        let (a, b, _) = stats.affine(i % p.channels, gamma, beta, eps);
        affine_relu(y, plane(i), a, b);
    });
    (y, stats)
}

/// `y = max(0, a·x + b)` over a plane.
#[multiversion(targets = "simd")]
fn affine_relu(y: &mut [f32], x: &[f32], a: f32, b: f32) {
    y.iter_mut().zip(x).for_each(|(y, &x)| *y = (a * x + b).max(0.0));
}

/// `dx = a·(g − mg − x̂·mgx)` over a plane, with `(g, x̂) = at(x, dy)`.
#[multiversion(targets = "simd")]
fn input_grad(
    dx: &mut [f32],
    x: &[f32],
    dy: &[f32],
    at: impl Fn(f32, f32) -> (f32, f32),
    (a, mg, mgx): (f32, f32, f32),
) {
    for ((d, &x), &g) in dx.iter_mut().zip(x).zip(dy) {
        let (g, xh) = at(x, g);
        *d = a * (g - mg - xh * mgx);
    }
}

/// The backward pass: `(dx, dγ, dβ)` from the output gradient `dy`.
pub fn backward<'a>(
    p: &Planes,
    x: &'a [f32],
    (gamma, beta, eps): (&[f32], &[f32], f64),
    stats: &Stats,
    dy: &'a [f32],
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let plane = |v: &'a [f32], i: usize| -> &'a [f32] { &v[i * p.plane..(i + 1) * p.plane] };
    // Per channel: the gradient that passes the ReLU, and x̂, of an element.
    let grad_at = |c: usize| {
        let ((a, b, inv), m) = (stats.affine(c, gamma, beta, eps), stats.mean[c]);
        move |x: f32, g: f32| (if a * x + b > 0.0 { g } else { 0.0 }, (x - m) * inv)
    };
    let sums = p.per_channel(|c, i| {
        let (xs, gs, at) = (plane(x, i), plane(dy, i), grad_at(c));
        sums(xs.len(), |j| {
            let (g, xh) = at(xs[j], gs[j]);
            (g, g * xh)
        })
    });
    let dbeta: Vec<f32> = sums.iter().map(|s| s.0 as f32).collect();
    let dgamma: Vec<f32> = sums.iter().map(|s| s.1 as f32).collect();
    let mut dx = zeros(x.len());
    dx.par_chunks_mut(p.plane).enumerate().for_each(|(i, dx)| {
        let c = i % p.channels;
        let (a, at) = (stats.affine(c, gamma, beta, eps).0, grad_at(c));
        let (mg, mgx) = ((sums[c].0 / p.count()) as f32, (sums[c].1 / p.count()) as f32);
        input_grad(dx, plane(x, i), plane(dy, i), at, (a, mg, mgx));
    });
    (dx, dgamma, dbeta)
}
