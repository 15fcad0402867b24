//! Binary dictionary blob (in progress).
