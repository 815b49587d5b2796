//! What the operator looks at: the terminal view, the live Foxglove view and the
//! paper's figures.

pub mod live;
pub mod plot;
pub mod view;
