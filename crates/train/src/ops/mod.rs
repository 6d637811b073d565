//! The network's two heavy operations on the CPU, with their gradients. burn's flex
//! backend computes a convolution's gradients with generic fallbacks (a transposed
//! convolution for the input, a convolution with the output gradient as its kernel for the
//! weights) and batch norm out of a dozen whole-tensor elementwise passes each way. Measured
//! on this 2-core machine for the W=1 network at batch 16, the convolution gradients took
//! 310 ms and batch norm + ReLU 265 ms of a 640 ms training step. [`conv`] computes
//! convolutions as im2col + GEMM (`gemm`), [`bn_relu`] batch norm fused with the ReLU after
//! it, in two passes each way.
//!
//! [`conv2d`] and [`bn_relu_train`] route through the [`CpuOps`] backend extension: on the
//! flex CPU device (with or without autodiff) to these kernels, with handwritten backward
//! passes; on every other device (wgpu, cuda) to burn's own operations, unchanged.

pub mod bn_relu;
pub mod conv;
pub mod upsample;

use bn_relu::{Planes, Stats};
use burn::backend::autodiff::NodeId;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::ops::ModuleOps;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, AutodiffBackend, Backend, Dispatch, Flex, TensorMetadata, backend_extension};
use burn::nn::BatchNorm;
use burn::tensor::ops::ConvOptions;
use burn::tensor::{DType, Device, Shape, Tensor, TensorData};
use conv::ConvShape;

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
}

type Triple<B> = (FloatTensor<B>, FloatTensor<B>, FloatTensor<B>);

/// burn's batch norm (training) and ReLU.
fn burns_bn_relu_train<B: Backend>(
    x: FloatTensor<B>,
    gamma: FloatTensor<B>,
    beta: FloatTensor<B>,
    eps: f64,
) -> Triple<B> {
    let r = B::batch_norm_train(x, gamma, beta, eps);
    (B::relu(r.output), r.mean, r.variance)
}

/// burn's gradients of [`burns_bn_relu_train`].
fn burns_bn_relu_train_grad<B: Backend>(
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
fn burns_upsample2x<B: Backend>(x: FloatTensor<B>) -> FloatTensor<B> {
    let [b, c, h, w] = x.shape().dims();
    let x = B::float_expand(B::float_reshape(x, [b, c, h, 1, w, 1].into()), [b, c, h, 2, w, 2].into());
    B::float_reshape(x, [b, c, 2 * h, 2 * w].into())
}

/// The gradient of [`burns_upsample2x`].
fn burns_upsample2x_grad<B: Backend>(grad: FloatTensor<B>) -> FloatTensor<B> {
    let [b, c, h2, w2] = grad.shape().dims();
    let g = B::float_reshape(grad, [b, c, h2 / 2, 2, w2 / 2, 2].into());
    let g = B::float_sum_dim(B::float_sum_dim(g, 5), 3);
    B::float_reshape(g, [b, c, h2 / 2, w2 / 2].into())
}

/// The kernels' geometry for these tensors, if they compute it (f32, groups 1,
/// dilation 1, square kernel, the same stride and padding on both axes).
fn geometry(x: &FlexTensor, w: &FlexTensor, o: &ConvOptions<2>) -> Option<ConvShape> {
    let (xs, ws, pad) = (x.shape(), w.shape(), o.padding_begin());
    let plain = all_f32(&[x, w])
        && o.groups == 1
        && o.dilation == [1, 1]
        && o.stride[0] == o.stride[1]
        && !o.is_asymmetric()
        && pad[0] == pad[1]
        && xs.num_dims() == 4
        && ws.num_dims() == 4
        && ws[1] == xs[1]
        && ws[2] == ws[3];
    if !plain {
        return None;
    }
    let s = ConvShape {
        batch: xs[0],
        cin: xs[1],
        h: xs[2],
        w: xs[3],
        cout: ws[0],
        k: ws[2],
        stride: o.stride[0],
        pad: pad[0],
    };
    s.valid().then_some(s)
}

/// Whether `grad` is an f32 output gradient of the convolution `s`.
fn fits(grad: &FlexTensor, s: &ConvShape) -> bool {
    all_f32(&[grad]) && grad.shape().as_slice() == [s.batch, s.cout, s.ho(), s.wo()]
}

/// A tensor in contiguous row-major order (itself when it already is).
fn dense(t: FlexTensor) -> FlexTensor {
    if t.is_contiguous() { t } else { t.to_contiguous() }
}

/// The elements of a [`dense`] f32 tensor ([`geometry`] checked the dtype).
fn values(t: &FlexTensor) -> &[f32] {
    t.as_slice::<f32>().unwrap_or_default()
}

fn tensor(values: Vec<f32>, shape: impl Into<Shape>) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(values, shape))
}

fn all_f32(ts: &[&FlexTensor]) -> bool {
    ts.iter().all(|t| t.dtype() == DType::F32)
}

/// The layout [`bn_relu`] computes for `x` (`[batch, channels, ...]`, non-empty) with
/// `per_channel` tensors of one value per channel, all f32.
fn planes(x: &FlexTensor, per_channel: &[&FlexTensor]) -> Option<Planes> {
    let shape = x.shape();
    let ok = all_f32(&[x])
        && all_f32(per_channel)
        && shape.num_dims() >= 2
        && shape.num_elements() > 0
        && per_channel.iter().all(|t| t.shape().num_elements() == shape[1]);
    ok.then(|| Planes {
        batch: shape[0],
        channels: shape[1],
        plane: shape.num_elements() / (shape[0] * shape[1]),
    })
}

impl CpuOps for Flex {
    fn milsd_conv2d(x: FlexTensor, weight: FlexTensor, options: ConvOptions<2>) -> FlexTensor {
        let Some(s) = geometry(&x, &weight, &options) else {
            return Self::conv2d(x, weight, None, options);
        };
        let (x, weight) = (dense(x), dense(weight));
        let y = conv::forward(&s, values(&x), values(&weight));
        tensor(y, [s.batch, s.cout, s.ho(), s.wo()])
    }

    fn milsd_conv2d_x_grad(
        x: FlexTensor,
        weight: FlexTensor,
        grad: FlexTensor,
        options: ConvOptions<2>,
    ) -> FlexTensor {
        let s = geometry(&x, &weight, &options).filter(|s| fits(&grad, s));
        let Some(s) = s else {
            return Self::conv2d_x_backward(x, weight, grad, options);
        };
        let (weight, grad) = (dense(weight), dense(grad));
        let dx = conv::input_grad(&s, values(&weight), values(&grad));
        tensor(dx, [s.batch, s.cin, s.h, s.w])
    }

    fn milsd_conv2d_weight_grad(
        x: FlexTensor,
        weight: FlexTensor,
        grad: FlexTensor,
        options: ConvOptions<2>,
    ) -> FlexTensor {
        let s = geometry(&x, &weight, &options).filter(|s| fits(&grad, s));
        let Some(s) = s else {
            return Self::conv2d_weight_backward(x, weight, grad, options);
        };
        let (x, grad) = (dense(x), dense(grad));
        let dw = conv::weight_grad(&s, values(&x), values(&grad));
        tensor(dw, [s.cout, s.cin, s.k, s.k])
    }

    fn milsd_bn_relu_train(
        x: FlexTensor,
        gamma: FlexTensor,
        beta: FlexTensor,
        epsilon: f64,
    ) -> (FlexTensor, FlexTensor, FlexTensor) {
        let Some(p) = planes(&x, &[&gamma, &beta]) else {
            return burns_bn_relu_train::<Self>(x, gamma, beta, epsilon);
        };
        let (x, gamma, beta) = (dense(x), dense(gamma), dense(beta));
        let (y, stats) = bn_relu::forward(&p, values(&x), values(&gamma), values(&beta), epsilon);
        let c = [p.channels];
        (tensor(y, x.shape()), tensor(stats.mean, c), tensor(stats.var, c))
    }

    fn milsd_bn_relu_train_grad(
        x: FlexTensor,
        gamma: FlexTensor,
        beta: FlexTensor,
        mean: FlexTensor,
        variance: FlexTensor,
        epsilon: f64,
        grad: FlexTensor,
    ) -> (FlexTensor, FlexTensor, FlexTensor) {
        let p = planes(&x, &[&gamma, &beta, &mean, &variance])
            .filter(|_| all_f32(&[&grad]) && grad.shape() == x.shape());
        let Some(p) = p else {
            return burns_bn_relu_train_grad::<Self>(x, [gamma, beta, mean, variance], epsilon, grad);
        };
        let [x, gamma, beta, mean, variance, grad] = [x, gamma, beta, mean, variance, grad].map(dense);
        let stats = Stats { mean: values(&mean).to_vec(), var: values(&variance).to_vec() };
        let params = (values(&gamma), values(&beta), epsilon);
        let (dx, dgamma, dbeta) = bn_relu::backward(&p, values(&x), params, &stats, values(&grad));
        let c = [p.channels];
        (tensor(dx, x.shape()), tensor(dgamma, c), tensor(dbeta, c))
    }

    fn milsd_upsample2x(x: FlexTensor) -> FlexTensor {
        if !all_f32(&[&x]) {
            return burns_upsample2x::<Self>(x);
        }
        let [b, c, h, w] = x.shape().dims();
        let x = dense(x);
        tensor(upsample::forward(values(&x), h, w), [b, c, 2 * h, 2 * w])
    }

    fn milsd_upsample2x_grad(grad: FlexTensor) -> FlexTensor {
        if !all_f32(&[&grad]) {
            return burns_upsample2x_grad::<Self>(grad);
        }
        let [b, c, h2, w2] = grad.shape().dims();
        let grad = dense(grad);
        tensor(upsample::backward(values(&grad), h2 / 2, w2 / 2), [b, c, h2 / 2, w2 / 2])
    }
}

/// The backward pass of [`CpuOps::milsd_conv2d`] under autodiff: the inner
/// backend's two gradient kernels.
#[derive(Debug)]
struct ConvGrad;

impl<B: CpuOps> Backward<B, 2> for ConvGrad {
    type State = (NodeId, NodeId, ConvOptions<2>);

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, checkpointer: &mut Checkpointer) {
        let [node_x, node_w] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        let (x_state, w_state, options) = ops.state;
        let x = checkpointer.retrieve_node_output::<B::FloatTensorPrimitive>(x_state);
        let w = checkpointer.retrieve_node_output::<B::FloatTensorPrimitive>(w_state);
        if let Some(node) = node_x {
            let dx = B::milsd_conv2d_x_grad(x.clone(), w.clone(), grad.clone(), options.clone());
            grads.register::<B>(node.id, dx);
        }
        if let Some(node) = node_w {
            grads.register::<B>(node.id, B::milsd_conv2d_weight_grad(x, w, grad, options));
        }
    }
}

impl<B: CpuOps, C: CheckpointStrategy> CpuOps for Autodiff<B, C> {
    fn milsd_conv2d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        options: ConvOptions<2>,
    ) -> FloatTensor<Self> {
        match ConvGrad.prepare::<C>([x.node(), weight.node()]).compute_bound().stateful() {
            OpsKind::Tracked(mut prep) => {
                let x_state = prep.checkpoint(&x);
                let w_state = prep.checkpoint(&weight);
                let y = B::milsd_conv2d(x.into_primitive(), weight.into_primitive(), options.clone());
                prep.finish((x_state, w_state, options), y)
            }
            OpsKind::UnTracked(prep) => {
                prep.finish(B::milsd_conv2d(x.into_primitive(), weight.into_primitive(), options))
            }
        }
    }

    fn milsd_upsample2x(x: FloatTensor<Self>) -> FloatTensor<Self> {
        let prep = UpsampleGrad.prepare::<C>([x.node()]).compute_bound();
        prep.stateless(B::milsd_upsample2x(x.into_primitive()))
    }

    fn milsd_bn_relu_train(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        epsilon: f64,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        let prep = BnReluGrad.prepare::<C>([x.node(), gamma.node(), beta.node()]).compute_bound().stateful();
        let (g, b) = (gamma.into_primitive(), beta.into_primitive());
        match prep {
            OpsKind::Tracked(mut prep) => {
                let x_state = prep.checkpoint(&x);
                let (y, mean, var) =
                    B::milsd_bn_relu_train(x.into_primitive(), g.clone(), b.clone(), epsilon);
                let state = (x_state, [g, b, mean.clone(), var.clone()], epsilon);
                (prep.finish(state, y), Self::from_inner(mean), Self::from_inner(var))
            }
            OpsKind::UnTracked(prep) => {
                let (y, mean, var) = B::milsd_bn_relu_train(x.into_primitive(), g, b, epsilon);
                (prep.finish(y), Self::from_inner(mean), Self::from_inner(var))
            }
        }
    }
}

/// The backward pass of [`CpuOps::milsd_bn_relu_train`] under autodiff.
#[derive(Debug)]
struct BnReluGrad;

impl<B: CpuOps> Backward<B, 3> for BnReluGrad {
    /// The input (checkpointed), gamma, beta, the batch statistics, epsilon.
    type State = (NodeId, [B::FloatTensorPrimitive; 4], f64);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, checkpointer: &mut Checkpointer) {
        let [node_x, node_gamma, node_beta] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        let (x_state, [gamma, beta, mean, var], eps) = ops.state;
        let x = checkpointer.retrieve_node_output::<B::FloatTensorPrimitive>(x_state);
        let (dx, dgamma, dbeta) = B::milsd_bn_relu_train_grad(x, gamma, beta, mean, var, eps, grad);
        for (node, g) in [(node_x, dx), (node_gamma, dgamma), (node_beta, dbeta)] {
            if let Some(node) = node {
                grads.register::<B>(node.id, g);
            }
        }
    }
}

/// The backward pass of [`CpuOps::milsd_upsample2x`] under autodiff (stateless).
#[derive(Debug)]
struct UpsampleGrad;

impl<B: CpuOps> Backward<B, 1> for UpsampleGrad {
    type State = ();

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        if let Some(node) = node {
            grads.register::<B>(node.id, B::milsd_upsample2x_grad(grad));
        }
    }
}

/// Whether tensors on `device` run on the flex CPU backend (with or without autodiff).
fn on_flex(device: &Device) -> bool {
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

/// `conv2d(x, weight) (+ bias)`: the flex CPU backend runs [`kernels`], any other backend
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
    use burn::tensor::Distribution;

    /// The flex route (kernels + handwritten backward) against burn's own `conv2d` and its
    /// autodiff, on the same random values: output and all three gradients.
    #[test]
    fn flex_route_matches_burns_conv_and_gradients() {
        let device = Device::flex().autodiff();
        for (stride, pad, k, bias) in [(2, 1, 3, false), (1, 1, 3, true), (1, 0, 1, false), (2, 0, 3, true)] {
            let x =
                Tensor::<4>::random([3, 5, 13, 11], Distribution::Normal(0.0, 1.0), &device).require_grad();
            let w = Tensor::<4>::random([7, 5, k, k], Distribution::Normal(0.0, 1.0), &device).require_grad();
            let b = bias
                .then(|| Tensor::<1>::random([7], Distribution::Normal(0.0, 1.0), &device).require_grad());
            let options = ConvOptions::new([stride, stride], [pad, pad], [1, 1], 1);
            let ours = conv2d(x.clone(), w.clone(), b.clone(), options.clone());
            let theirs = burn::tensor::module::conv2d(x.clone(), w.clone(), b.clone(), options);
            // A fixed, non-uniform output gradient.
            let g = Tensor::<4>::random(ours.dims(), Distribution::Normal(0.0, 1.0), &device);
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
        for shape in [[4, 3, 9, 7], [2, 5, 1, 1], [1, 2, 16, 16]] {
            // Two separate layers (clones would share their running state), same parameters.
            let gamma = Tensor::<1>::random([shape[1]], Distribution::Normal(1.0, 0.5), &device);
            let beta = Tensor::<1>::random([shape[1]], Distribution::Normal(0.0, 0.5), &device);
            let layer = || {
                let mut bn = BatchNormConfig::new(shape[1]).init(&device);
                bn.gamma = burn::module::Param::from_tensor(gamma.clone().require_grad());
                bn.beta = burn::module::Param::from_tensor(beta.clone().require_grad());
                bn
            };
            let (ours, theirs) = (layer(), layer());
            let x = Tensor::<4>::random(shape, Distribution::Normal(0.5, 2.0), &device).require_grad();
            let g = Tensor::<4>::random(shape, Distribution::Normal(0.0, 1.0), &device);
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

    /// The flex upsampling against broadcasting: output and input gradient.
    #[test]
    fn flex_upsample_matches_broadcasting() {
        let device = Device::flex().autodiff();
        let x = Tensor::<4>::random([2, 3, 5, 7], Distribution::Normal(0.0, 1.0), &device).require_grad();
        let g = Tensor::<4>::random([2, 3, 10, 14], Distribution::Normal(0.0, 1.0), &device);
        let ours = upsample2x(x.clone());
        let theirs = x.clone().reshape([2, 3, 5, 1, 7, 1]).expand([2, 3, 5, 2, 7, 2]).reshape([2, 3, 10, 14]);
        let (ga, gb) = ((ours.clone() * g.clone()).sum().backward(), (theirs.clone() * g).sum().backward());
        assert_eq!(ours.into_data(), theirs.into_data());
        let d = (x.grad(&ga).unwrap() - x.grad(&gb).unwrap()).abs().max().into_scalar::<f32>();
        assert!(d < 1e-5, "input gradient differs by {d}");
    }
}
