//! `ocellus triangulate`: the offline tool from recorded 2-D observations to 3-D points.
