//! CRC-valid frames with any message id and payload into the service's
//! message handlers.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| mavlink_bridge::fuzzing::drive_message(data));
