//! Host tools that read other programs' files (`import` feature).

pub mod import;
pub mod report;
