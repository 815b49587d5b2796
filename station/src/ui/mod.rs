//! What the operator looks at: the terminal view and the paper's figures.

pub mod plot;
pub mod view;
