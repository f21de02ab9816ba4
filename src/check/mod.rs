//! Name resolution and type checking: AST → [`Problem`].

pub mod problem;

pub use problem::*;
