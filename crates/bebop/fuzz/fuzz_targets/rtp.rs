//! Fuzz target: any run of datagrams through the RTP/H.264 depacketizer
//! (`skyframe_bebop::fuzz_checks::rtp_stream` states the contract).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| skyframe_bebop::fuzz_checks::rtp_stream(data));
