#![no_main]
// see knr::fuzz::params for what it takes and checks
libfuzzer_sys::fuzz_target!(|data: &[u8]| knr::fuzz::params(data));
