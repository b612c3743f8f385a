//! The engine under cancellation, extreme numbers and many demonstrations (no daemon). One
//! module per concern; `support` holds the team they share.

mod cancel;
mod demos;
mod robust;
mod support;
