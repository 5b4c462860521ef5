#![no_main]
// see knr::fuzz::mcap for what it takes and checks
libfuzzer_sys::fuzz_target!(|data: &[u8]| knr::fuzz::mcap(data));
