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
        VehicleKind::Can => {
            let car = l2d_vehicle::can::CanVehicle::new(
                &cfg.can,
                &cfg.control,
                &cfg.camera,
                &cfg.sim,
                cfg.seed,
            )?;
            // On a real car without a real-time priority for the controller thread, the
            // optimisation gives way instead (vehicle/CAN.md).
            if let Some((_, Some(l2d_vehicle::can::realtime::Priority::Normal(why)))) =
                car.tick_stats()
            {
                let n = crate::controller_bench::nice_optimiser_pool();
                tracing::warn!(
                    "the CAN controller thread has no real-time priority ({why}); the \
                     optimisation's {n} threads run at nice +{}",
                    crate::controller_bench::OPTIMISER_NICE
                );
            }
            Ok(Box::new(car))
        }
    }
}
