//! Times the training step's heavy operations for each layer of the W=1 network at batch
//! 16 (256x256 input), burn's flex implementation against `milsd_train::ops`, in one run:
//! convolution forward, input gradient and weight gradient, and batch norm + ReLU forward
//! and backward, the x2 upsampling forward and backward. Prints milliseconds of both and the ratio burn/ours.
//! Then the two ways `milsd_train::ops::conv` can compute a 3x3 stride-1 convolution,
//! shifted views (the baseline) against Winograd's F(2×2, 3×3), for each such layer of the
//! W=1 and the W=4 network and of the W=4 long-lines network (dilated): milliseconds of
//! both and the ratio views/Winograd.
//!
//! Usage: cargo run --release -p milsd-train --example train_ops

use burn::backend::{Dispatch, ops::ModuleOps, tensor::FloatTensor};
use burn::nn::BatchNormConfig;
use burn::tensor::ops::ConvOptions;
use burn::tensor::{Device, Distribution, Tensor};
use milsd_train::ops::conv::{ConvShape, Method, forward_by, input_grad_by, weight_grad_by};
use milsd_train::ops::{CpuOps, bn_relu_train, conv2d, upsample2x};
use std::time::Instant;

/// A convolution gradient: `(x, weight, output gradient, options)`.
type GradOp = fn(
    FloatTensor<Dispatch>,
    FloatTensor<Dispatch>,
    FloatTensor<Dispatch>,
    ConvOptions<2>,
) -> FloatTensor<Dispatch>;

/// Mean milliseconds of `f` over 5 runs after one warm-up.
fn ms(mut f: impl FnMut()) -> f64 {
    f();
    let t0 = Instant::now();
    for _ in 0..5 {
        f();
    }
    t0.elapsed().as_secs_f64() / 5.0 * 1e3
}

fn report(what: &str, burn: f64, ours: f64) {
    println!("{what:<34} burn {burn:7.2} ms   ours {ours:7.2} ms   ratio {:5.2}", burn / ours);
}

fn main() {
    let plain = Device::flex();
    let train = Device::flex().autodiff();
    let rnd = |shape: [usize; 4], d: &Device| Tensor::<4>::random(shape, Distribution::Normal(0.0, 1.0), d);
    let (mut total_burn, mut total_ours) = (0.0, 0.0);
    // (cin, cout, input size, stride, kernel) of the W=1 network's convolutions.
    for (cin, cout, h, s, k) in [
        (1, 8, 256, 2, 3),
        (8, 16, 128, 2, 3),
        (16, 32, 64, 1, 3),
        (32, 32, 64, 1, 3),
        (32, 32, 64, 1, 3),
        (32, 8, 64, 1, 1),
        (8, 4, 128, 1, 3),
    ] {
        let o = ConvOptions::new([s, s], [k / 2, k / 2], [1, 1], 1);
        let ho = (h + 2 * (k / 2) - k) / s + 1;
        let (x, w, g) =
            (rnd([16, cin, h, h], &plain), rnd([cout, cin, k, k], &plain), rnd([16, cout, ho, ho], &plain));
        let d = |t: &Tensor<4>| t.clone().into_dispatch();
        let name = format!("conv {cin}->{cout} {h}² s{s} k{k}");
        let grad = |f: GradOp| {
            ms(|| drop(Tensor::<4>::from_dispatch(f(d(&x), d(&w), d(&g), o.clone())).into_data()))
        };
        let pairs = [
            (
                "forward",
                ms(|| {
                    drop(
                        Tensor::<4>::from_dispatch(Dispatch::conv2d(d(&x), d(&w), None, o.clone()))
                            .into_data(),
                    )
                }),
                ms(|| drop(conv2d(x.clone(), w.clone(), None, o.clone()).into_data())),
            ),
            ("input grad", grad(Dispatch::conv2d_x_backward), grad(Dispatch::milsd_conv2d_x_grad)),
            ("weight grad", grad(Dispatch::conv2d_weight_backward), grad(Dispatch::milsd_conv2d_weight_grad)),
        ];
        for (part, b, ours) in pairs {
            report(&format!("{name} {part}"), b, ours);
            total_burn += b;
            total_ours += ours;
        }
    }
    for (c, h) in [(8, 128), (16, 64), (32, 64), (32, 64), (32, 64), (8, 64)] {
        let bn = BatchNormConfig::new(c).init(&train);
        let x = rnd([16, c, h, h], &train).require_grad();
        let step = |y: Tensor<4>| drop(x.grad(&y.sum().backward()).map(|g| g.into_data()));
        let b = ms(|| step(burn::tensor::activation::relu(bn.forward(x.clone()))));
        let ours = ms(|| step(bn_relu_train(&bn, x.clone())));
        report(&format!("bn+relu {c}x{h}² forward+backward"), b, ours);
        total_burn += b;
        total_ours += ours;
    }
    let x = rnd([16, 8, 64, 64], &train).require_grad();
    let step = |y: Tensor<4>| drop(x.grad(&y.sum().backward()).map(|g| g.into_data()));
    let b = ms(|| {
        step(
            x.clone().reshape([16, 8, 64, 1, 64, 1]).expand([16, 8, 64, 2, 64, 2]).reshape([16, 8, 128, 128]),
        )
    });
    let ours = ms(|| step(upsample2x(x.clone())));
    report("upsample x2 8x64² forward+backward", b, ours);
    report("sum (every layer once)", total_burn + b, total_ours + ours);
    conv_methods(&plain);
}

/// Views against Winograd on the 3x3 stride-1 layers of the W=1 and W=4 networks and of
/// the W=4 long-lines network (`d321`: dilations 3, 2, 1): the three backbone layers at
/// 64² and the head at 128².
fn conv_methods(device: &Device) {
    let rnd = |shape: [usize; 4]| {
        let t = Tensor::<4>::random(shape, Distribution::Normal(0.0, 1.0), device);
        t.into_data().try_to_vec::<f32>().unwrap_or_default()
    };
    let nets = [
        ("W=1", [(16, 32, 64, 1), (32, 32, 64, 1), (32, 32, 64, 1), (8, 4, 128, 1)]),
        ("W=4", [(64, 128, 64, 1), (128, 128, 64, 1), (128, 128, 64, 1), (32, 4, 128, 1)]),
        ("W=4 d321", [(64, 128, 64, 3), (128, 128, 64, 2), (128, 128, 64, 1), (32, 4, 128, 1)]),
    ];
    for (net, layers) in nets {
        let (mut views, mut wino) = (0.0, 0.0);
        for (cin, cout, h, d) in layers {
            let s = ConvShape { batch: 16, cin, h, w: h, cout, k: 3, stride: 1, dilation: d, pad: d };
            let (x, w, dy) = (rnd([16, cin, h, h]), rnd([cout, cin, 3, 3]), rnd([16, cout, h, h]));
            let time = |m: Method| {
                [
                    ms(|| drop(forward_by(m, &s, &x, &w))),
                    ms(|| drop(input_grad_by(m, &s, &w, &dy))),
                    ms(|| drop(weight_grad_by(m, &s, &x, &dy))),
                ]
            };
            let (v, g) = (time(Method::Views), time(Method::Winograd));
            for (part, (v, g)) in ["forward", "input grad", "weight grad"].iter().zip(v.iter().zip(&g)) {
                println!(
                    "{net} conv {cin}->{cout} {h}² dilation {d} {part:<12} views {v:8.2} ms   Winograd {g:8.2} ms   ratio {:5.2}",
                    v / g
                );
            }
            views += v.iter().sum::<f64>();
            wino += g.iter().sum::<f64>();
        }
        println!(
            "{net} its 3x3 stride-1 layers, three products each: views {views:.1} ms   Winograd {wino:.1} ms   ratio {:.2}",
            views / wino
        );
    }
}
