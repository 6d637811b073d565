//! Times the two ways `milsd_train::ops::conv` can compute the network's 3x3 stride-1
//! convolutions, at batch 16 (256x256 input), in one run: shifted views (the baseline)
//! against Winograd's F(2×2, 3×3), forward, input gradient and weight gradient, for each
//! such layer of the W=1 and the W=4 network. Prints milliseconds of both and the ratio
//! views/Winograd, per layer and summed per network.
//!
//! Usage: cargo run --release -p milsd-train --example conv_methods

use milsd_train::ops::conv::{ConvShape, Method, forward_by, input_grad_by, weight_grad_by};
use std::time::Instant;

/// Mean milliseconds of `f` over 5 runs after one warm-up.
fn ms(mut f: impl FnMut()) -> f64 {
    f();
    let t0 = Instant::now();
    for _ in 0..5 {
        f();
    }
    t0.elapsed().as_secs_f64() / 5.0 * 1e3
}

/// Values in [-1, 1) from a xorshift generator.
fn values(n: usize, seed: u64) -> Vec<f32> {
    let mut z = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..n)
        .map(|_| {
            z ^= z << 13;
            z ^= z >> 7;
            z ^= z << 17;
            (z >> 40) as f32 / (1u64 << 23) as f32 - 1.0
        })
        .collect()
}

fn main() {
    // (width, [(cin, cout, input side)]) of each network's 3x3 stride-1 layers: the three
    // backbone layers at 64² and the head at 128².
    let nets = [
        (1, [(16, 32, 64), (32, 32, 64), (32, 32, 64), (8, 4, 128)]),
        (4, [(64, 128, 64), (128, 128, 64), (128, 128, 64), (32, 4, 128)]),
    ];
    for (width, layers) in nets {
        let (mut views, mut wino) = (0.0, 0.0);
        for (cin, cout, h) in layers {
            let s = ConvShape { batch: 16, cin, h, w: h, cout, k: 3, stride: 1, dilation: 1, pad: 1 };
            let (x, w) = (values(s.batch * cin * h * h, 1), values(cout * cin * 9, 2));
            let dy = values(s.batch * cout * s.ho() * s.wo(), 3);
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
                    "W={width} conv {cin}->{cout} {h}² {part:<12} views {v:8.2} ms   Winograd {g:8.2} ms   ratio {:5.2}",
                    v / g
                );
            }
            views += v.iter().sum::<f64>();
            wino += g.iter().sum::<f64>();
        }
        println!(
            "W={width} all 3x3 stride-1 layers, three products: views {views:.1} ms   Winograd {wino:.1} ms   ratio {:.2}",
            views / wino
        );
    }
}
