//! Raw bytes into the ground-station frame decoder and service.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| mavlink_bridge::fuzzing::drive_bytes(data));
