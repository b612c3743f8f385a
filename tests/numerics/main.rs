//! The library's numerics without a daemon: the GP against scikit-learn, the solver against
//! brute force, the strategies on the paper's problems, and the engine under cancellation,
//! extreme numbers and many demonstrations. `support` holds what they share.

mod cancel;
mod demos;
mod gp_reference;
mod robust;
mod solver_bruteforce;
mod strategies;
mod support;
