//! stprim host library.
