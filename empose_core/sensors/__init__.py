"""Virtual and real EM sensors: sensor sets and names, per-model sites, sensor frames, subject
offsets, normalisation (``paper`` | ``deploy``). See ``docs/sensors.md``.

Frames: SMPL y-up world (facing +z, +x = subject's left), metres, radians. Rotation matrices have
the sensor axes as columns (x = tangent, y = bitangent, z = skin normal).
"""
from empose_core.sensors.frames import (frame_from_normal_tangent, ring_normals, safe_normalize,
                                        sensor_frames, sensor_frames_from_mesh)
from empose_core.sensors.measurements import SensorMeasurements
from empose_core.sensors.normalisation import (MODES, DeployNormaliser, NormalisationFrame,
                                               NormalisedMeasurements, deploy_denormalise_targets,
                                               deploy_frame, deploy_normalise, deploy_normalise_targets,
                                               heading_from_rotation, normalise_measurements,
                                               paper_frame, paper_normalise_sensors,
                                               paper_normalise_smpl, sensor_names_root_index)
from empose_core.sensors.offsets import (SubjectOffsets, apply_offsets, estimate_subject_offsets,
                                         random_subject_offsets, remove_offsets, sample_translations)
from empose_core.sensors.sets import (NUM_SENSORS, ROOT_PROXY_SENSOR, SENSOR_CONSTANTS,
                                      SENSOR_HARDWARE_IDS, SENSOR_NAMES, SENSOR_SEGMENT_JOINT,
                                      SENSOR_SET_6, SENSOR_SET_12, SENSOR_TAGS, SensorSet,
                                      canonical_sensor_name, get_sensor_set, sensor_index)
from empose_core.sensors.sites import (DEFAULT_MODEL_SITE_VERTEX_IDS, SITE_RULES,
                                       SMPLH_SITE_VERTEX_IDS, SiteRule, SiteTable, auxiliary_vertices,
                                       dominant_joints, rule_site_vertex, rule_site_vertices,
                                       site_table)
from empose_core.sensors.virtual import SensorPoses, VirtualSensors, virtual_sensors_from_mesh

__all__ = [
    "SensorMeasurements",
    # sets
    "NUM_SENSORS", "ROOT_PROXY_SENSOR", "SENSOR_CONSTANTS", "SENSOR_HARDWARE_IDS", "SENSOR_NAMES",
    "SENSOR_SEGMENT_JOINT", "SENSOR_SET_6", "SENSOR_SET_12", "SENSOR_TAGS", "SensorSet",
    "canonical_sensor_name", "get_sensor_set", "sensor_index",
    # sites
    "DEFAULT_MODEL_SITE_VERTEX_IDS", "SITE_RULES", "SMPLH_SITE_VERTEX_IDS", "SiteRule", "SiteTable",
    "auxiliary_vertices", "dominant_joints", "rule_site_vertex", "rule_site_vertices", "site_table",
    # frames
    "frame_from_normal_tangent", "ring_normals", "safe_normalize", "sensor_frames",
    "sensor_frames_from_mesh",
    # virtual
    "SensorPoses", "VirtualSensors", "virtual_sensors_from_mesh",
    # offsets
    "SubjectOffsets", "apply_offsets", "estimate_subject_offsets", "random_subject_offsets",
    "remove_offsets", "sample_translations",
    # normalisation
    "MODES", "DeployNormaliser", "NormalisationFrame", "NormalisedMeasurements",
    "deploy_denormalise_targets", "deploy_frame", "deploy_normalise", "deploy_normalise_targets",
    "heading_from_rotation", "normalise_measurements", "paper_frame", "paper_normalise_sensors",
    "paper_normalise_smpl", "sensor_names_root_index",
]
