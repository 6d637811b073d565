"""The MiLSD training step in PyTorch on the CPU, for bench/train_throughput: the same
network (3x3 convs 8,16,32,32,32 x W with strides 2,2,1,1,1, BN + ReLU, 1x1 reduce to
max(8, 8W), nearest x2, 3x3 head to 4 maps), BCE on the center + 2 x L1 on the geometry
masked to center > 0.1, Adam, random 256x256 inputs and targets."""
import argparse
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


def net(w):
    chans, strides, layers, c = [8, 16, 32, 32, 32], [2, 2, 1, 1, 1], [], 1
    for ch, s in zip(chans, strides):
        layers += [nn.Conv2d(c, ch * w, 3, s, 1, bias=False), nn.BatchNorm2d(ch * w), nn.ReLU()]
        c = ch * w
    r = max(8, 8 * w)
    layers += [nn.Conv2d(c, r, 1, bias=False), nn.BatchNorm2d(r), nn.ReLU(), nn.Upsample(scale_factor=2), nn.Conv2d(r, 4, 3, 1, 1)]
    return nn.Sequential(*layers)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--width", type=int, default=1)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(42)
    model = net(a.width)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    x = torch.rand(a.batch, 1, 256, 256)
    t = torch.rand(a.batch, 4, 128, 128)
    timed = 0.0
    for step in range(a.warmup + a.steps):
        t0 = time.perf_counter()
        y = model(x)
        center = F.binary_cross_entropy_with_logits(y[:, :1], t[:, :1])
        mask = (t[:, :1] > 0.1).float()
        geo = (mask * (y[:, 1:] - t[:, 1:]).abs()).sum() / mask.sum().clamp(min=1.0)
        loss = center + 2.0 * geo
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step >= a.warmup:
            timed += time.perf_counter() - t0
    print(f"pytorch {torch.__version__} CPU, {a.threads} threads: W={a.width} batch {a.batch}, {a.steps} steps")
    print(f"images_per_s={a.steps * a.batch / timed:.2f}")


if __name__ == "__main__":
    main()
