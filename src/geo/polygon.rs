//! Plot polygons in the local metric frame.
