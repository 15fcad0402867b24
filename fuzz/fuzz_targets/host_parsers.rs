//! libFuzzer target: [`stprim_tests::fuzz::host_parsers`].
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| stprim_tests::fuzz::host_parsers(data));
