"""The parameters every fine-tuning algorithm shares (train_street_to_gis,
train_depth, train_street2sat): the spatial hold-out, the time budget and
the seed, declared and read in one place."""
from qgis.core import QgsProcessingParameterNumber


def add_hold_out_and_budget(algorithm):
    algorithm.addParameter(QgsProcessingParameterNumber("VALIDATION_FRACTION", "Share of the area held out",
                                                        QgsProcessingParameterNumber.Double, 0.3,
                                                        minValue=0.05, maxValue=0.9))
    algorithm.addParameter(QgsProcessingParameterNumber("BLOCK_SIZE", "Side of the hold-out blocks (m)",
                                                        QgsProcessingParameterNumber.Double, 50.0, minValue=2.0))
    algorithm.addParameter(QgsProcessingParameterNumber("TIME_LIMIT", "Time limit (minutes)",
                                                        QgsProcessingParameterNumber.Double, 15.0, minValue=0.05))
    algorithm.addParameter(QgsProcessingParameterNumber("SEED", "Seed", QgsProcessingParameterNumber.Integer, 0,
                                                        minValue=0))


def hold_out_and_budget(algorithm, parameters, context) -> dict:
    """The shared settings as the fine-tuning options' keyword arguments."""
    return {"validation_fraction": algorithm.parameterAsDouble(parameters, "VALIDATION_FRACTION", context),
            "block_m": algorithm.parameterAsDouble(parameters, "BLOCK_SIZE", context),
            "time_limit_min": algorithm.parameterAsDouble(parameters, "TIME_LIMIT", context),
            "seed": algorithm.parameterAsInt(parameters, "SEED", context)}
