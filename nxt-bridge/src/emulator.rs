//! An emulated NXT brick (work in progress).
