//! The bounded OSC framing on its own: never panics, and whatever it accepts rosc decodes
//! without unbounded recursion.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = xrfusion_protocols::osc::decode(data);
});
