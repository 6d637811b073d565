//! [`CpuOps`] under autodiff: each operation records a backward pass that calls the inner
//! backend's gradient operations (the flex kernels on the CPU).

use super::{CpuOps, Triple};
use burn::backend::autodiff::NodeId;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, AutodiffBackend};
use burn::tensor::ops::ConvOptions;

/// The backward pass of [`CpuOps::milsd_conv2d`]: the inner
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

    fn milsd_loss(
        pred: FloatTensor<Self>,
        target: FloatTensor<Self>,
    ) -> (FloatTensor<Self>, FloatTensor<Self>) {
        let prep = LossGrad.prepare::<C>([pred.node()]).compute_bound().stateful();
        let (total, terms, grad) = B::milsd_loss_and_grad(pred.into_primitive(), target.into_primitive());
        let total = match prep {
            OpsKind::Tracked(prep) => prep.finish(grad, total),
            OpsKind::UnTracked(prep) => prep.finish(total),
        };
        (total, Self::from_inner(terms))
    }

    fn milsd_loss_and_grad(pred: FloatTensor<Self>, target: FloatTensor<Self>) -> Triple<Self> {
        let (total, terms, grad) = B::milsd_loss_and_grad(pred.into_primitive(), target.into_primitive());
        (Self::from_inner(total), Self::from_inner(terms), Self::from_inner(grad))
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

/// The backward pass of [`CpuOps::milsd_loss`]: the gradient its forward pass computed,
/// scaled by the total's.
#[derive(Debug)]
struct LossGrad;

impl<B: CpuOps> Backward<B, 1> for LossGrad {
    /// `d total / d pred`.
    type State = B::FloatTensorPrimitive;

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        if let Some(node) = node {
            let scale = B::float_reshape(grad, [1, 1, 1, 1].into());
            grads.register::<B>(node.id, B::float_mul(ops.state, scale));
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
