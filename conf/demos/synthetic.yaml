# The calibrated synthetic human driver (docs/human.md) drives the plant; laps cached under $MPCIL_CACHE.
_target_: mpcil.demos.SyntheticDemos
n_laps: 10                 # the paper's 10 laps
seed: 0                    # the driver's seed: the same laps for every row and training seed
driver: {}                 # overrides of the driver calibrated on this plant (docs/human.md),
                           # e.g. demos.driver.delay=0.25; keys: mpcil.human.DriverParams
