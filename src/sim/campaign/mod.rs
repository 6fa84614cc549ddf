//! `birotor campaign`: Monte Carlo over sampled failures on the realistic plant.
pub mod run;
pub mod sample;
pub mod spec;
pub mod table;
