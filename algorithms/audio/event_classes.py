"""The urban sound event classes of the shipped classifier and the simulated
soundscape (issue 18; the thesis's 13 ESC-50 classes are the model for the
list). Code = position in the tuple; a user's model brings its own list in
its contract and the step reads that one."""

AUDIO_EVENT_CLASSES = (
    "car_horn", "siren", "dog_bark", "engine_idling", "jackhammer", "drilling",
    "children_playing", "street_music", "bicycle_bell", "footsteps", "door_slam", "bus",
)
AUDIO_EVENT_CODES = {name: code for code, name in enumerate(AUDIO_EVENT_CLASSES)}
