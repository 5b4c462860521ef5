#![no_main]
// see knr::fuzz::message for what it takes and checks
libfuzzer_sys::fuzz_target!(|data: &[u8]| knr::fuzz::message(data));
