//! libFuzzer target: [`stprim_tests::fuzz::amc`].
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| stprim_tests::fuzz::amc(data));
