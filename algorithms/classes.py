"""The class table (DESIGN.md): codes, names and display colours shared by
every raster, polygon layer, model and style. The only place they are written;
everything else imports them from here."""
from __future__ import annotations

CLASS_CODES = {"other": 0, "road": 1, "sidewalk": 2, "building": 3,
               "vegetation": 4, "crosswalk": 5}
CLASS_NAMES = {code: name for name, code in CLASS_CODES.items()}
NODATA = 255
# Display colours (RGB) of the classes, for previews and QML styles.
CLASS_COLORS = {0: (160, 160, 160), 1: (90, 90, 100), 2: (230, 190, 120), 3: (200, 70, 60),
                4: (60, 160, 60), 5: (250, 250, 250)}
# The classes a municipality publishes as reference polygon layers, in layer order.
REFERENCE_CLASSES = ("road", "sidewalk", "crosswalk", "building", "vegetation")
# Rasterising reference polygons: later classes are burnt over earlier ones
# (a crosswalk over its road, a building over anything it overlaps).
BURN_ORDER = ("vegetation", "sidewalk", "road", "crosswalk", "building")


def class_name(code):
    """Name of ``code``, or the code as text for a class outside the table."""
    return CLASS_NAMES.get(int(code), str(code))


def class_color(code, default=(128, 128, 128)):
    return CLASS_COLORS.get(int(code), default)


def palette_entries(indent="        "):
    """The QML ``paletteEntry`` lines of the class raster's paletted style."""
    return "\n".join(
        f'{indent}<paletteEntry value="{code}" color="#{r:02x}{g:02x}{b:02x}" label="{CLASS_NAMES[code]}" alpha="255"/>'
        for code, (r, g, b) in sorted(CLASS_COLORS.items()))


def codes_from_contract(classes):
    """A model contract's ``{"code": "name"}`` -> {int code: name}."""
    return {int(code): str(name) for code, name in dict(classes).items()}
