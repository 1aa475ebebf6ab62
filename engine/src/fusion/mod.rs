//! The fusion stage: frame-set assembly, parallel 2-D detection, correspondence and
//! triangulation, tracking, and the `tracks` publication.

pub mod assembly;
pub mod pipeline;
pub mod stage;
