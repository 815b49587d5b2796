//! The cell's dynamics: the arm with its joint friction, the Sunrise-like
//! controller, the hand, the sticks and their contacts.

pub mod arm;
pub mod contact;
pub mod controller;
pub mod hand;
pub mod stick;
pub mod world;
