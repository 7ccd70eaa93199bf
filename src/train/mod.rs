//! Training: Adam, stateless and stateful (TBPTT) epochs, the std / pt / ft strategies and early
//! stopping on a hold-out of whole training runs.

pub mod adam;
