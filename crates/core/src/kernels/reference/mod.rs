//! Plain reference kernels: nested loops in the order of the math, no tricks.

mod conv2d_1x1_s8;
mod conv2d_3x3_s8;
// The engine fuses the upsample into the head's reads; the tests prove that exact.
#[cfg(test)]
mod upsample2x_s8;

pub use conv2d_1x1_s8::conv2d_1x1_s8;
pub use conv2d_3x3_s8::conv2d_3x3_s8;
#[cfg(test)]
pub use upsample2x_s8::upsample2x_s8;
