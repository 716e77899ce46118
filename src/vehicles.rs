//! Building the vehicle a config asks for.

use anyhow::Result;
use l2d_vehicle::Vehicle;
use l2d_vehicle::sim::vehicle::SimVehicle;

use crate::config::{Config, VehicleKind};

/// The vehicle of `cfg`: the simulator, or a CAN car.
pub fn build(cfg: &Config) -> Result<Box<dyn Vehicle>> {
    match cfg.vehicle.kind {
        VehicleKind::Sim => Ok(Box::new(SimVehicle::new(
            &cfg.sim,
            &cfg.camera,
            &cfg.control,
            cfg.seed,
        ))),
        VehicleKind::Can => Ok(Box::new(l2d_vehicle::can::CanVehicle::new(
            &cfg.can,
            &cfg.control,
            &cfg.camera,
            &cfg.sim,
            cfg.seed,
        )?)),
    }
}
