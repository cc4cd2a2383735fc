"""Measurement regions (PFC measure spheres): stress, porosity, coordination (docs/model.md §6.3)."""
from jaxdem.measure.regions import (RegionMeasure, Regions, average, axial_radial, lens_volume,
                                    mean_stress, measure_regions, vessel_average_stress,
                                    vessel_regions, wall_contact_dyadic)

__all__ = ["RegionMeasure", "Regions", "average", "axial_radial", "lens_volume", "mean_stress",
           "measure_regions", "vessel_average_stress", "vessel_regions",
           "wall_contact_dyadic"]
