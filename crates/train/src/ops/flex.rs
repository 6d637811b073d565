//! [`CpuOps`] on the flex CPU backend: the kernels of [`conv`], [`bn_relu`] and
//! [`upsample`] on f32 tensors; any other operand (another dtype, a geometry they do not
//! compute) goes to burn's own operation.

use super::{
    CpuOps, bn_relu, burns_bn_relu_train, burns_bn_relu_train_grad, burns_upsample2x, burns_upsample2x_grad,
    conv, loss, upsample,
};
use bn_relu::{Planes, Stats};
use burn::backend::Flex;
use burn::backend::TensorMetadata;
use burn::backend::flex::FlexTensor;
use burn::backend::ops::{FloatTensorOps, ModuleOps};
use burn::tensor::ops::ConvOptions;
use burn::tensor::{DType, FloatDType, Shape, TensorData};
use conv::ConvShape;

/// The kernels' geometry for these tensors, if they compute it (f32, groups 1, square
/// kernel, the same stride, dilation and padding on both axes).
fn geometry(x: &FlexTensor, w: &FlexTensor, o: &ConvOptions<2>) -> Option<ConvShape> {
    let (xs, ws, pad) = (x.shape(), w.shape(), o.padding_begin());
    let plain = all_f32(&[x, w])
        && o.groups == 1
        && o.dilation[0] == o.dilation[1]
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
        dilation: o.dilation[0],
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

/// burn's operands of a convolution gradient.
type GradOperands = (FlexTensor, FlexTensor, FlexTensor, ConvOptions<2>);

/// A convolution gradient: `kernel(shape, x, weight, output gradient)` → `(values, shape)`
/// where the kernels compute the geometry ([`geometry`], [`fits`]), else burn's `fallback`.
fn conv_grad(
    (x, weight, grad, options): GradOperands,
    kernel: impl Fn(&ConvShape, &[f32], &[f32], &[f32]) -> (Vec<f32>, [usize; 4]),
    fallback: fn(FlexTensor, FlexTensor, FlexTensor, ConvOptions<2>) -> FlexTensor,
) -> FlexTensor {
    let s = geometry(&x, &weight, &options).filter(|s| fits(&grad, s));
    let Some(s) = s else {
        return fallback(x, weight, grad, options);
    };
    let [x, weight, grad] = [x, weight, grad].map(dense);
    let (v, shape) = kernel(&s, values(&x), values(&weight), values(&grad));
    tensor(v, shape)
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
        let kernel = |s: &ConvShape, _: &[f32], w: &[f32], g: &[f32]| {
            (conv::input_grad(s, w, g), [s.batch, s.cin, s.h, s.w])
        };
        conv_grad((x, weight, grad, options), kernel, Self::conv2d_x_backward)
    }

    fn milsd_conv2d_weight_grad(
        x: FlexTensor,
        weight: FlexTensor,
        grad: FlexTensor,
        options: ConvOptions<2>,
    ) -> FlexTensor {
        let kernel = |s: &ConvShape, x: &[f32], _: &[f32], g: &[f32]| {
            (conv::weight_grad(s, x, g), [s.cout, s.cin, s.k, s.k])
        };
        conv_grad((x, weight, grad, options), kernel, Self::conv2d_weight_backward)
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

    fn milsd_loss_and_grad(pred: FlexTensor, target: FlexTensor) -> (FlexTensor, FlexTensor, FlexTensor) {
        let [pred, target] = [pred, target].map(|t| dense(Self::float_cast(t, FloatDType::F32)));
        let shape = pred.shape();
        assert!(
            shape.num_dims() == 4 && shape == target.shape(),
            "milsd_loss: prediction {shape:?} and target {:?} must be the same [B, maps, H, W]",
            target.shape()
        );
        let s = loss::Maps { batch: shape[0], maps: shape[1], plane: shape[2] * shape[3] };
        let ([total, center, geometry], grad) = loss::loss_and_grad(&s, values(&pred), values(&target));
        (tensor(vec![total], [1]), tensor(vec![center, geometry], [2]), tensor(grad, shape))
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
