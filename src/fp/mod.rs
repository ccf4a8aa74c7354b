//! Foundation policies (FB, HILP). Filled by the foundation-policy work (issue "Foundation
//! policies with memory"); this crate does not yet ship them.
