"""Component metadata, as PX4 serves it: COMPONENT_METADATA points at a general metadata file on MAVLink
FTP, which names the parameter metadata file; QGroundControl and MAVSDK's component_metadata plugin
download both and read each parameter's type, default, range and description from them.

PX4's URI is `mftp://etc/extras/component_general.json.xz`; the files here are the same JSON schemas
(MAVLink's component_metadata general schema, version 1, and PX4's parameter metadata, version 1),
xz-compressed with CRC32 checks, built from the parameter table (`service/params.py`) once per process.

COMPONENT_METADATA (id 397) is in no pymavlink dialect: identity.HandBuiltMessage builds it (CRC extra 182,
as MAVLink's common.xml defines it), as it builds PROTOCOL_VERSION."""

from __future__ import annotations

import json
import lzma
import struct
import zlib
from functools import cache

from skytrack.service.identity import HandBuiltMessage
from skytrack.service.params import PARAMS, ParamType

MSG_ID_COMPONENT_METADATA = 397
EXTRAS_DIR = "etc/extras"
GENERAL_FILE = "component_general.json.xz"
PARAMETERS_FILE = "parameters.json.xz"
GENERAL_URI = f"mftp://{EXTRAS_DIR}/{GENERAL_FILE}"
COMP_METADATA_TYPE_PARAMETER = 1


class ComponentMetadataMessage(HandBuiltMessage):
    """COMPONENT_METADATA: time_boot_ms, file_crc (uint32), uri (char[100])."""

    id = MSG_ID_COMPONENT_METADATA
    msgname = "COMPONENT_METADATA"
    fieldnames = ["time_boot_ms", "file_crc", "uri"]
    ordered_fieldnames = fieldnames
    crc_extra = 182
    unpacker = struct.Struct("<II100s")


def _xz(document: dict) -> bytes:
    text = json.dumps(document, indent=1, sort_keys=True).encode()
    return lzma.compress(text, format=lzma.FORMAT_XZ, check=lzma.CHECK_CRC32)


def _parameter(spec) -> dict:
    integer = spec.type is ParamType.INT32
    cast = int if integer else float
    return {
        "name": spec.name,
        "type": "Int32" if integer else "Float",
        "default": cast(spec.default),
        "min": cast(spec.minimum),
        "max": cast(spec.maximum),
        "shortDesc": spec.description.split(". ")[0].rstrip("."),
        "longDesc": spec.description,
        "group": spec.name.split("_")[0],
    }


@cache
def files() -> dict[str, bytes]:
    """The files served under /etc/extras: the parameter metadata and the general file naming it."""
    parameters = _xz({"version": 1, "parameters": [_parameter(s) for s in PARAMS]})
    general = _xz(
        {
            "version": 1,
            "vendorName": "skytrack",
            "modelName": "skytrack SITL (JSBSim F450)",
            "metadataTypes": [
                {
                    "type": COMP_METADATA_TYPE_PARAMETER,
                    "uri": f"mftp://{EXTRAS_DIR}/{PARAMETERS_FILE}",
                    "fileCrc": zlib.crc32(parameters),
                }
            ],
        }
    )
    return {GENERAL_FILE: general, PARAMETERS_FILE: parameters}


def component_metadata(time_boot_ms: int) -> ComponentMetadataMessage:
    """The autopilot's answer to REQUEST_MESSAGE(COMPONENT_METADATA): where its general metadata lies."""
    return ComponentMetadataMessage(time_boot_ms, zlib.crc32(files()[GENERAL_FILE]), GENERAL_URI)
