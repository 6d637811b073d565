//! The network's two heavy operations on the CPU, with their gradients. burn's flex
//! backend computes a convolution's gradients with generic fallbacks (a transposed
//! convolution for the input, a convolution with the output gradient as its kernel for the
//! weights) and batch norm out of a dozen whole-tensor elementwise passes each way; the two
//! took most of a training step (the figures are in the model card and
//! `cargo run --release -p milsd-train --example train_ops`). [`conv`] computes
//! convolutions as GEMMs (`gemm`), [`bn_relu`] batch norm fused with the ReLU after it, in
//! two passes each way, [`upsample`] the x2 upsampling and [`loss`] the loss with its
//! gradient in one pass.
//!
//! [`conv2d`], [`bn_relu_train`], [`upsample2x`] and [`crate::loss::loss`] route through
//! the [`CpuOps`] backend extension: on the flex CPU device (with or without autodiff) to
//! these kernels, with handwritten backward passes; on every other device (wgpu, cuda) to
//! burn's own operations, unchanged.
pub mod bn_relu;
pub mod conv;
pub mod loss;
pub mod upsample;

mod autodiff;
mod flex;

use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, Dispatch, TensorMetadata, backend_extension};
use burn::nn::BatchNorm;
use burn::tensor::ops::ConvOptions;
use burn::tensor::{Device, Tensor};

/// The operations a backend may supply its own kernels and gradients for; the default
/// bodies are burn's.
#[backend_extension(Flex, Autodiff)]
pub trait CpuOps: Backend {
    /// `conv2d(x, weight)` without bias.
    fn milsd_conv2d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        options: ConvOptions<2>,
    ) -> FloatTensor<Self> {
        Self::conv2d(x, weight, None, options)
    }
    /// The gradient of [`CpuOps::milsd_conv2d`] with respect to `x`.
    fn milsd_conv2d_x_grad(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        options: ConvOptions<2>,
    ) -> FloatTensor<Self> {
        Self::conv2d_x_backward(x, weight, grad, options)
    }
    /// The gradient of [`CpuOps::milsd_conv2d`] with respect to `weight`.
    fn milsd_conv2d_weight_grad(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        options: ConvOptions<2>,
    ) -> FloatTensor<Self> {
        Self::conv2d_weight_backward(x, weight, grad, options)
    }
    /// `relu(batch_norm(x))` with the batch's statistics: `(output, mean, biased variance)`.
    fn milsd_bn_relu_train(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        epsilon: f64,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        burns_bn_relu_train::<Self>(x, gamma, beta, epsilon)
    }
    /// The gradients `(x, gamma, beta)` of [`CpuOps::milsd_bn_relu_train`] given its output
    /// gradient and the statistics it returned.
    #[allow(clippy::too_many_arguments)]
    fn milsd_bn_relu_train_grad(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        mean: FloatTensor<Self>,
        variance: FloatTensor<Self>,
        epsilon: f64,
        grad: FloatTensor<Self>,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        burns_bn_relu_train_grad::<Self>(x, [gamma, beta, mean, variance], epsilon, grad)
    }
    /// Nearest-neighbour x2 upsampling `[B, C, H, W]` → `[B, C, 2H, 2W]`.
    fn milsd_upsample2x(x: FloatTensor<Self>) -> FloatTensor<Self> {
        burns_upsample2x::<Self>(x)
    }
    /// The gradient of [`CpuOps::milsd_upsample2x`]: the sum over each 2x2 block.
    fn milsd_upsample2x_grad(grad: FloatTensor<Self>) -> FloatTensor<Self> {
        burns_upsample2x_grad::<Self>(grad)
    }
    /// The loss of [`crate::loss`] of `pred` against `target` (`[B, maps, H, W]`): the
    /// total `[1]` (tracked under autodiff) and the center and geometry terms `[2]`.
    fn milsd_loss(
        pred: FloatTensor<Self>,
        target: FloatTensor<Self>,
    ) -> (FloatTensor<Self>, FloatTensor<Self>) {
        let (total, terms, _) = Self::milsd_loss_and_grad(pred, target);
        (total, terms)
    }
    /// [`CpuOps::milsd_loss`] (untracked) and the gradient of its total with respect to `pred`.
    fn milsd_loss_and_grad(
        pred: FloatTensor<Self>,
        target: FloatTensor<Self>,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);
}

pub(crate) type Triple<B> = (FloatTensor<B>, FloatTensor<B>, FloatTensor<B>);

/// `n` zeros, written by the rayon pool: a kernel's output buffer. (`vec![0.0; n]` zeroes
/// reused memory on the calling thread alone, an 8 MB activation at a time, while the
/// other core waits.)
pub(crate) fn zeros(n: usize) -> Vec<f32> {
    use rayon::prelude::*;
    let mut v = Vec::with_capacity(n);
    v.par_extend(rayon::iter::repeat_n(0.0f32, n));
    v
}

/// burn's batch norm (training) and ReLU.
pub(crate) fn burns_bn_relu_train<B: Backend>(
    x: FloatTensor<B>,
    gamma: FloatTensor<B>,
    beta: FloatTensor<B>,
    eps: f64,
) -> Triple<B> {
    let r = B::batch_norm_train(x, gamma, beta, eps);
    (B::relu(r.output), r.mean, r.variance)
}

/// burn's gradients of [`burns_bn_relu_train`].
pub(crate) fn burns_bn_relu_train_grad<B: Backend>(
    x: FloatTensor<B>,
    [gamma, beta, mean, variance]: [FloatTensor<B>; 4],
    eps: f64,
    grad: FloatTensor<B>,
) -> Triple<B> {
    let y = B::batch_norm(x.clone(), gamma.clone(), beta, mean.clone(), variance.clone(), eps);
    let grad = B::relu_backward(y, grad);
    let r = B::batch_norm_train_backward(x, gamma, mean, variance, eps, grad);
    (r.x_grad, r.gamma_grad, r.beta_grad)
}

/// Upsampling by broadcasting, which every backend has.
pub(crate) fn burns_upsample2x<B: Backend>(x: FloatTensor<B>) -> FloatTensor<B> {
    let [b, c, h, w] = x.shape().dims();
    let x = B::float_expand(B::float_reshape(x, [b, c, h, 1, w, 1].into()), [b, c, h, 2, w, 2].into());
    B::float_reshape(x, [b, c, 2 * h, 2 * w].into())
}

/// The gradient of [`burns_upsample2x`].
pub(crate) fn burns_upsample2x_grad<B: Backend>(grad: FloatTensor<B>) -> FloatTensor<B> {
    let [b, c, h2, w2] = grad.shape().dims();
    let g = B::float_reshape(grad, [b, c, h2 / 2, 2, w2 / 2, 2].into());
    let g = B::float_sum_dim(B::float_sum_dim(g, 5), 3);
    B::float_reshape(g, [b, c, h2 / 2, w2 / 2].into())
}

/// Whether tensors on `device` run on the flex CPU backend (with or without autodiff).
pub(crate) fn on_flex(device: &Device) -> bool {
    *device == Device::flex() || *device == Device::flex().autodiff()
}

/// `relu(bn(x))` in training mode: `x` normalized with its batch statistics, which update
/// `bn`'s running statistics exactly as burn's `BatchNorm::forward` does. On the flex CPU
/// device through [`bn_relu`]; elsewhere through burn.
pub fn bn_relu_train(bn: &BatchNorm, x: Tensor<4>) -> Tensor<4> {
    let device = x.device();
    let (y, mean, var) = if on_flex(&device) {
        let (y, m, v) = <Dispatch as CpuOps>::milsd_bn_relu_train(
            x.into_dispatch(),
            bn.gamma.val().into_dispatch(),
            bn.beta.val().into_dispatch(),
            bn.epsilon,
        );
        (Tensor::from_dispatch(y), Tensor::<1>::from_dispatch(m), Tensor::<1>::from_dispatch(v))
    } else {
        let r = burn::tensor::module::batch_norm_train(x, bn.gamma.val(), bn.beta.val(), bn.epsilon);
        (burn::tensor::activation::relu(r.output), r.mean, r.variance)
    };
    let blend = |old: Tensor<1>, new: Tensor<1>| {
        old.to_device(&device)
            .mul_scalar(1.0 - bn.momentum)
            .add(new.detach().mul_scalar(bn.momentum))
            .detach()
    };
    bn.running_mean.update(blend(bn.running_mean.value_sync(), mean));
    bn.running_var.update(blend(bn.running_var.value_sync(), var));
    y
}

/// Nearest-neighbour x2 upsampling `[B, C, H, W]` → `[B, C, 2H, 2W]`: on the flex CPU
/// device through [`upsample`]; elsewhere by broadcasting.
pub fn upsample2x(x: Tensor<4>) -> Tensor<4> {
    if !on_flex(&x.device()) {
        let [b, c, h, w] = x.dims();
        return x.reshape([b, c, h, 1, w, 1]).expand([b, c, h, 2, w, 2]).reshape([b, c, 2 * h, 2 * w]);
    }
    Tensor::from_dispatch(<Dispatch as CpuOps>::milsd_upsample2x(x.into_dispatch()))
}

/// `conv2d(x, weight) (+ bias)`: the flex CPU backend runs [`conv`], any other backend
/// burn's `conv2d`.
pub fn conv2d(
    x: Tensor<4>,
    weight: Tensor<4>,
    bias: Option<Tensor<1>>,
    options: ConvOptions<2>,
) -> Tensor<4> {
    if !on_flex(&x.device()) {
        return burn::tensor::module::conv2d(x, weight, bias, options);
    }
    let y = Tensor::from_dispatch(<Dispatch as CpuOps>::milsd_conv2d(
        x.into_dispatch(),
        weight.into_dispatch(),
        options,
    ));
    match bias {
        Some(b) => {
            let c = b.dims()[0];
            y + b.reshape([1, c, 1, 1])
        }
        None => y,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// A tensor of uniform values in `mean ± 2·spread`, the same every run (a test of its
    /// own seed, not the device's shared one).
    fn values<const D: usize>(shape: [usize; D], mean: f32, spread: f32, device: &Device) -> Tensor<D> {
        let n: usize = shape.iter().product();
        let mut rng = rand::rngs::StdRng::seed_from_u64(n as u64 ^ mean.to_bits() as u64);
        let v: Vec<f32> = (0..n).map(|_| mean + spread * rng.random_range(-2.0f32..2.0)).collect();
        Tensor::from_data(burn::tensor::TensorData::new(v, shape), device)
    }

    /// The flex route (kernels + handwritten backward) against burn's own `conv2d` and its
    /// autodiff, on the same random values: output and all three gradients.
    #[test]
    fn flex_route_matches_burns_conv_and_gradients() {
        let device = Device::flex().autodiff();
        for (stride, pad, k, bias) in [(2, 1, 3, false), (1, 1, 3, true), (1, 0, 1, false), (2, 0, 3, true)] {
            let x = values::<4>([3, 5, 13, 11], 0.0, 1.0, &device).require_grad();
            let w = values::<4>([7, 5, k, k], 0.0, 1.0, &device).require_grad();
            let b = bias.then(|| values::<1>([7], 0.0, 1.0, &device).require_grad());
            let options = ConvOptions::new([stride, stride], [pad, pad], [1, 1], 1);
            let ours = conv2d(x.clone(), w.clone(), b.clone(), options.clone());
            let theirs = burn::tensor::module::conv2d(x.clone(), w.clone(), b.clone(), options);
            // A fixed, non-uniform output gradient.
            let g = values::<4>(ours.dims(), 0.0, 1.0, &device);
            let (ga, gb) =
                ((ours.clone() * g.clone()).sum().backward(), (theirs.clone() * g).sum().backward());
            let close = |a: Tensor<4>, b: Tensor<4>, what: &str| {
                let diff = (a - b).abs().max().into_scalar::<f32>();
                assert!(diff < 1e-4, "stride {stride} k {k}: {what} differs by {diff}");
            };
            close(ours, theirs, "output");
            close(x.grad(&ga).unwrap(), x.grad(&gb).unwrap(), "input gradient");
            close(w.grad(&ga).unwrap(), w.grad(&gb).unwrap(), "weight gradient");
            if let Some(b) = b {
                let d = (b.grad(&ga).unwrap() - b.grad(&gb).unwrap()).abs().max().into_scalar::<f32>();
                assert!(d < 1e-4, "bias gradient differs by {d}");
            }
        }
    }
    /// The fused flex batch norm + ReLU against burn's `BatchNorm` and ReLU: output, the
    /// gradients of the input, gamma and beta, and the running statistics it leaves.
    #[test]
    fn flex_bn_relu_matches_burns() {
        use burn::nn::BatchNormConfig;
        let device = Device::flex().autodiff();
        // At least a dozen values per channel: with two, the batch variance can be near 0
        // and burn's f32 statistics (the reference here) lose the digits compared.
        for shape in [[4, 3, 9, 7], [3, 5, 2, 3], [1, 2, 16, 16]] {
            // Two separate layers (clones would share their running state), same parameters.
            let gamma = values::<1>([shape[1]], 1.0, 0.5, &device);
            let beta = values::<1>([shape[1]], 0.0, 0.5, &device);
            let layer = || {
                let mut bn = BatchNormConfig::new(shape[1]).init(&device);
                bn.gamma = burn::module::Param::from_tensor(gamma.clone().require_grad());
                bn.beta = burn::module::Param::from_tensor(beta.clone().require_grad());
                bn
            };
            let (ours, theirs) = (layer(), layer());
            let x = values::<4>(shape, 0.5, 2.0, &device).require_grad();
            let g = values::<4>(shape, 0.0, 1.0, &device);
            let a = bn_relu_train(&ours, x.clone());
            let b = burn::tensor::activation::relu(theirs.forward(x.clone()));
            let (ga, gb) = ((a.clone() * g.clone()).sum().backward(), (b.clone() * g).sum().backward());
            let diff = |p: Tensor<4>, q: Tensor<4>| (p - q).abs().max().into_scalar::<f32>();
            let diff1 = |p: Tensor<1>, q: Tensor<1>| (p - q).abs().max().into_scalar::<f32>();
            assert!(diff(a, b) < 1e-4, "{shape:?}: output");
            assert!(diff(x.grad(&ga).unwrap(), x.grad(&gb).unwrap()) < 1e-4, "{shape:?}: input gradient");
            let (pa, pb) = (&ours.gamma, &theirs.gamma);
            assert!(diff1(pa.grad(&ga).unwrap(), pb.grad(&gb).unwrap()) < 1e-3, "{shape:?}: gamma gradient");
            assert!(
                diff1(ours.beta.grad(&ga).unwrap(), theirs.beta.grad(&gb).unwrap()) < 1e-3,
                "{shape:?}: beta gradient"
            );
            assert!(
                diff1(ours.running_mean.value_sync(), theirs.running_mean.value_sync()) < 1e-5,
                "{shape:?}: running mean"
            );
            assert!(
                diff1(ours.running_var.value_sync(), theirs.running_var.value_sync()) < 1e-4,
                "{shape:?}: running variance"
            );
        }
    }

    /// The fused loss against the same loss from burn's tensor operations: total, both
    /// terms and the gradient of the total, for v6 (4 maps) and v1 (1 map), with and
    /// without cells above the mask threshold, with and without ignored center cells.
    #[test]
    fn fused_loss_matches_burns_tensor_ops() {
        use crate::loss::{from_tensor_ops, loss};
        let device = Device::flex().autodiff();
        for (maps, level, ignored) in [(4, 0.5, false), (1, 0.5, false), (4, -1.0, false), (4, 0.3, true)] {
            let shape = [3, maps, 9, 7];
            let pred = values::<4>(shape, 0.0, 2.0, &device).require_grad();
            // Targets in [0, 1] around the 0.1 threshold (level −1: all below it).
            let mut target = values::<4>(shape, level, 0.25, &device).clamp(0.0, 1.0).detach();
            if ignored {
                // Every third center cell without loss.
                let mut t = target.clone().into_data().try_to_vec::<f32>().unwrap();
                let plane = shape[2] * shape[3];
                for (at, v) in t.iter_mut().enumerate() {
                    if (at / plane).is_multiple_of(maps) && at.is_multiple_of(3) {
                        *v = milsd_data::targets::IGNORE;
                    }
                }
                target = Tensor::from_data(burn::tensor::TensorData::new(t, shape), &device);
            }
            let (a, b) = (loss(pred.clone(), target.clone()), from_tensor_ops(pred.clone(), target));
            let (ta, tb) = (a.total.clone().into_scalar::<f32>(), b.total.clone().into_scalar::<f32>());
            assert!((ta - tb).abs() < 1e-5 * tb.abs().max(1.0), "{maps} maps: total {ta} vs {tb}");
            assert!(ta.is_finite() && ta > 0.0);
            assert!((a.center - b.center).abs() < 1e-5, "{maps} maps: center {} vs {}", a.center, b.center);
            assert!((a.geometry - b.geometry).abs() < 1e-5, "{maps} maps: geometry");
            let (ga, gb) = (a.total.backward(), b.total.backward());
            let (da, db) = (pred.grad(&ga).unwrap(), pred.grad(&gb).unwrap());
            let d = (da.clone() - db).abs().max().into_scalar::<f32>();
            assert!(d < 1e-6, "{maps} maps: gradient differs by {d}");
            if ignored {
                let (g, plane) = (da.into_data().try_to_vec::<f32>().unwrap(), shape[2] * shape[3]);
                let center = |at: &usize| (at / plane).is_multiple_of(maps);
                assert!((0..g.len()).filter(center).filter(|at| at.is_multiple_of(3)).all(|at| g[at] == 0.0));
                assert!(
                    (0..g.len()).filter(center).filter(|at| !at.is_multiple_of(3)).all(|at| g[at] != 0.0)
                );
            }
        }
    }

    /// The flex upsampling against broadcasting: output and input gradient.
    #[test]
    fn flex_upsample_matches_broadcasting() {
        let device = Device::flex().autodiff();
        let x = values::<4>([2, 3, 5, 7], 0.0, 1.0, &device).require_grad();
        let g = values::<4>([2, 3, 10, 14], 0.0, 1.0, &device);
        let ours = upsample2x(x.clone());
        let theirs = x.clone().reshape([2, 3, 5, 1, 7, 1]).expand([2, 3, 5, 2, 7, 2]).reshape([2, 3, 10, 14]);
        let (ga, gb) = ((ours.clone() * g.clone()).sum().backward(), (theirs.clone() * g).sum().backward());
        assert_eq!(ours.into_data(), theirs.into_data());
        let d = (x.grad(&ga).unwrap() - x.grad(&gb).unwrap()).abs().max().into_scalar::<f32>();
        assert!(d < 1e-5, "input gradient differs by {d}");
    }
}
