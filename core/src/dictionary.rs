//! Fixed-capacity dictionary (in progress).
