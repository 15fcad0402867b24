//! libFuzzer target: [`stprim_tests::fuzz::device`].
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| stprim_tests::fuzz::device(data));
