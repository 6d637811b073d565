//! The MiLSD loss: BCE with logits on the center (or v1 line) map with
//! `pos_weight = min((1 − p)/p, 50)`, `p` the fraction of cells whose target exceeds 0.1,
//! plus 2.0 × L1 on the geometry maps, masked to those cells. A center target of
//! [`IGNORE`] carries no loss (its cell still counts in the mean).

use crate::ops::{CpuOps, on_flex};
use burn::backend::Dispatch;
use burn::tensor::Tensor;
use milsd_data::targets::{IGNORE, MASK_THRESHOLD};

/// Weight of the geometry term.
pub const GEOMETRY_WEIGHT: f32 = 2.0;
/// Cap of the positive weight.
pub const MAX_POS_WEIGHT: f32 = 50.0;

/// The center BCE's positive weight for `pos` of `cells` cells whose target exceeds
/// `MASK_THRESHOLD`: `(1 − p)/p` for their share `p` (at least one cell's), at most
/// [`MAX_POS_WEIGHT`].
pub fn pos_weight(pos: f32, cells: f32) -> f32 {
    let p = (pos / cells).max(1.0 / cells);
    ((1.0 - p) / p).min(MAX_POS_WEIGHT)
}

/// Loss terms of one batch.
pub struct LossParts {
    /// Total (differentiable).
    pub total: Tensor<1>,
    /// Center BCE value.
    pub center: f32,
    /// Geometry L1 value (0 for v1).
    pub geometry: f32,
}

/// `pred`, `target`: `[B, maps, H, W]`; map 0 holds logits / soft targets. On the flex CPU
/// device in one fused pass ([`crate::ops::loss`]), elsewhere by [`from_tensor_ops`].
pub fn loss(pred: Tensor<4>, target: Tensor<4>) -> LossParts {
    if !on_flex(&pred.device()) {
        return from_tensor_ops(pred, target);
    }
    let (total, terms) = <Dispatch as CpuOps>::milsd_loss(pred.into_dispatch(), target.into_dispatch());
    let terms = Tensor::<1>::from_dispatch(terms).into_data().try_to_vec::<f32>().unwrap_or_default();
    let term = |i: usize| terms.get(i).copied().unwrap_or(f32::NAN);
    LossParts { total: Tensor::from_dispatch(total), center: term(0), geometry: term(1) }
}

/// The loss from burn's tensor operations, on any backend.
pub fn from_tensor_ops(pred: Tensor<4>, target: Tensor<4>) -> LossParts {
    let [b, c, h, w] = pred.dims();
    let logits = pred.clone().narrow(1, 0, 1);
    let y = target.clone().narrow(1, 0, 1);
    let kept = y.clone().not_equal_elem(IGNORE).float();
    let y = y.clamp_min(0.0);
    let mask = y.clone().greater_elem(MASK_THRESHOLD).float();
    let n = (b * h * w) as f32;
    let pos = mask.clone().sum().into_scalar::<f32>();
    let pw = pos_weight(pos, n);
    // Stable BCE with logits and positive weight:
    // (1 − y)·x + (1 + (pw − 1)·y) · (log(1 + e^{−|x|}) + max(−x, 0)).
    let soft = logits.clone().abs().neg().exp().log1p() + logits.clone().neg().clamp_min(0.0);
    let bce =
        ((y.clone().neg().add_scalar(1.0) * logits) + (y.mul_scalar(pw - 1.0).add_scalar(1.0) * soft)) * kept;
    let center = bce.mean();
    if c == 1 {
        let v = center.clone().into_scalar::<f32>();
        return LossParts { total: center, center: v, geometry: 0.0 };
    }
    let geo_p = pred.narrow(1, 1, c - 1);
    let geo_t = target.narrow(1, 1, c - 1);
    let l1 = (geo_p - geo_t).abs() * mask.clone();
    let geometry = l1.sum() / (pos.max(1.0) * (c - 1) as f32);
    let (cv, gv) = (center.clone().into_scalar::<f32>(), geometry.clone().into_scalar::<f32>());
    // Summed over the geometry maps (mean per masked cell and map × maps).
    let total = center + geometry.mul_scalar(GEOMETRY_WEIGHT * (c - 1) as f32);
    LossParts { total, center: cv, geometry: gv * (c - 1) as f32 }
}
