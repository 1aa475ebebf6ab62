//! The offline tools: files in, files out, no rig running — `ocellus triangulate`
//! (recorded 2-D observations to 3-D points) and `ocellus detect` (markers in one image).

pub mod detect;
pub mod triangulate;
