//! Fuzz target: any datagram bytes through the whole codec
//! (`skyframe_bebop::fuzz_checks::datagram` states the contract).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|datagram: &[u8]| skyframe_bebop::fuzz_checks::datagram(datagram));
