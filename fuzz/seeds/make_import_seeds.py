#!/usr/bin/env python3
"""Writes the seed logs of the `import` fuzz target into this folder's
`import/`: the smallest ArduPilot DataFlash log and PX4 ULog that import into
a trace (a few samples of every stream the importers read), so that a short
fuzzing run starts from inputs that reach the trace assembly rather than
from bytes that stop at the magic number.

    python3 fuzz/seeds/make_import_seeds.py

The output is deterministic; the files are committed beside this script.
"""

import os
import struct

HERE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "import")

# --- ArduPilot DataFlash ------------------------------------------------------

DF_SIZES = {"B": 1, "b": 1, "H": 2, "h": 2, "I": 4, "i": 4, "f": 4, "Q": 8, "n": 4, "N": 16, "Z": 64}
DF_PACK = {"B": "B", "b": "b", "H": "H", "h": "h", "I": "I", "i": "i", "f": "f", "Q": "Q"}


def df_record(msg_type, payload):
    return bytes([0xA3, 0x95, msg_type]) + payload


def df_fmt(msg_type, name, fmt, labels):
    length = 3 + sum(DF_SIZES[c] for c in fmt)
    payload = struct.pack(
        "<BB4s16s64s", msg_type, length, name.encode(), fmt.encode(), labels.encode()
    )
    return df_record(0x80, payload)


def df_message(msg_type, fmt, *values):
    out = b""
    for c, v in zip(fmt, values):
        if c in DF_PACK:
            out += struct.pack("<" + DF_PACK[c], v)
        else:
            out += struct.pack(f"<{DF_SIZES[c]}s", v.encode())
    return df_record(msg_type, out)


def dataflash():
    formats = {
        "PARM": (0x40, "QNf", "TimeUS,Name,Value"),
        "EV": (0x41, "QB", "TimeUS,Id"),
        "IMU": (0x42, "Qffffff", "TimeUS,GyrX,GyrY,GyrZ,AccX,AccY,AccZ"),
        "ATT": (0x43, "Qfff", "TimeUS,Roll,Pitch,Yaw"),
        "RCOU": (0x44, "QHHHH", "TimeUS,C1,C2,C3,C4"),
        "MAG": (0x45, "Qfffffffff", "TimeUS,MagX,MagY,MagZ,OfsX,OfsY,OfsZ,MOfsX,MOfsY,MOfsZ"),
        "GPS": (0x46, "QBIHfffiif", "TimeUS,Status,GMS,GWk,Spd,GCrs,VZ,Lat,Lng,Alt"),
    }
    log = df_fmt(0x80, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns")
    for name, (t, fmt, labels) in formats.items():
        log += df_fmt(t, name, fmt, labels)

    def msg(name, *values):
        t, fmt, _ = formats[name]
        return df_message(t, fmt, *values)

    for name, value in [
        ("FRAME_CLASS", 1.0),
        ("MOT_PWM_MIN", 1000.0),
        ("MOT_PWM_MAX", 2000.0),
        ("COMPASS_DEC", 0.1),
        ("COMPASS_OFS_X", 20.0),
    ]:
        log += msg("PARM", 1000, name, value)
    log += msg("EV", 500_000, 10)
    for k in range(4):
        us = 1_000_000 + 100_000 * k
        log += msg("IMU", us, 0.01, -0.02, 0.1 * k, 0.1, -0.2, -9.8)
        log += msg("ATT", us, 1.5, -2.0, 10.0 * k)
        log += msg("RCOU", us, 1500, 1510, 1490, 1505)
        log += msg("MAG", us, 200.0, 50.0, 400.0 - k, 20.0, 0.0, 0.0, 1.0, 2.0, 3.0)
        if k % 2 == 1:
            log += msg(
                "GPS", us, 3, 300_000 + 100 * k, 2200, 2.5, 45.0, -0.1, 473_977_000, 85_456_000, 500.0
            )
    log += msg("EV", 1_500_000, 11)
    return log


# --- PX4 ULog -----------------------------------------------------------------


def ulog_message(kind, payload):
    return struct.pack("<HB", len(payload), ord(kind)) + payload


def ulog_key_value(kind, key, value):
    key = key.encode()
    return ulog_message(kind, bytes([len(key)]) + key + value)


def ulog():
    log = b"ULog\x01\x12\x35" + b"\x01" + struct.pack("<Q", 1_000)
    log += ulog_message("B", bytes(40))
    log += ulog_key_value("I", "char[3] sys_name", b"PX4")
    topics = [
        ("vehicle_attitude", "uint64_t timestamp;float[4] q;"),
        ("sensor_mag", "uint64_t timestamp;uint32_t device_id;float x;float y;float z;"),
        ("vehicle_magnetometer", "uint64_t timestamp;uint32_t device_id;float[3] magnetometer_ga;"),
        ("sensor_combined", "uint64_t timestamp;float[3] gyro_rad;float[3] accelerometer_m_s2;"),
        ("actuator_motors", "uint64_t timestamp;float[4] control;"),
        (
            "vehicle_gps_position",
            "uint64_t timestamp;uint64_t time_utc_usec;double latitude_deg;double longitude_deg;"
            "double altitude_msl_m;float vel_n_m_s;float vel_e_m_s;float vel_d_m_s;uint8_t fix_type;",
        ),
        ("actuator_armed", "uint64_t timestamp;bool armed;"),
        ("estimator_selector_status", "uint64_t timestamp;uint32_t mag_device_id;"),
    ]
    for name, fields in topics:
        log += ulog_message("F", f"{name}:{fields}".encode())
    for name, value in [
        ("int32_t CA_ROTOR_COUNT", struct.pack("<i", 4)),
        ("int32_t CAL_MAG0_ID", struct.pack("<i", 123)),
        ("int32_t CAL_MAG0_ROT", struct.pack("<i", 0)),
        ("float CAL_MAG0_XOFF", struct.pack("<f", 0.02)),
        ("float EKF2_MAG_DECL", struct.pack("<f", 3.0)),
    ]:
        log += ulog_key_value("P", name, value)
    ids = {}
    for i, (name, _) in enumerate(topics):
        ids[name] = i
        log += ulog_message("A", struct.pack("<BH", 0, i) + name.encode())

    def data(name, fmt, *values):
        return ulog_message("D", struct.pack("<H", ids[name]) + struct.pack("<" + fmt, *values))

    log += data("estimator_selector_status", "QI", 400_000, 123)
    log += data("actuator_armed", "Q?", 500_000, True)
    for k in range(4):
        us = 1_000_000 + 100_000 * k
        log += data("sensor_combined", "Q6f", us, 0.01, -0.02, 0.1 * k, 0.1, -0.2, -9.8)
        log += data("vehicle_attitude", "Q4f", us, 1.0, 0.01, -0.01, 0.05 * k)
        log += data("actuator_motors", "Q4f", us, 0.5, 0.51, 0.49, 0.5)
        log += data("sensor_mag", "QIfff", us, 123, 0.2, 0.05, 0.4 - 0.001 * k)
        log += data("vehicle_magnetometer", "QI3f", us, 123, 0.18, 0.05, 0.4 - 0.001 * k)
        if k % 2 == 1:
            log += data(
                "vehicle_gps_position", "QQdddfffB", us, 1_700_000_000_000_000 + us,
                47.3977, 8.5456, 500.0, 2.0, 1.0, -0.1, 3,
            )
    log += data("actuator_armed", "Q?", 1_500_000, False)
    return log


# --- Reproducers of bugs the target found -------------------------------------


def dataflash_fmt_length_blanked_by_a_later_short_fmt():
    """An FMT record whose length byte is the first byte of a second FMT
    record declaring a length below 3: blanking that second record's header
    to zero gives the first one length 0, and a message of its type then
    underflows `ardupilot-binlog`'s `msg_len - 3`."""
    log = bytes([0xA3, 0x95, 0x80, 0xFF, 0xA3, 0x95, 0x80, 0x2F, 0x00])
    log += bytes(89 - len(log))
    return log + bytes([0xA3, 0x95, 0xFF])


ULOG_HEADER = b"ULog\x01\x12\x35" + b"\x01" + bytes(8)


def ulog_parameter_key_past_its_end():
    """A parameter message whose key length runs past the message:
    `px4-ulog` slices the value from beyond the end (a parameter message
    with no bytes at all indexes its first byte the same way)."""
    return ULOG_HEADER + ulog_message("P", bytes([200]) + b"int32_t X")


def ulog_add_logged_shorter_than_its_ids():
    """An add-logged message of one byte: `px4-ulog` reads its message id
    from bytes 1..3 unchecked."""
    return ULOG_HEADER + ulog_message("B", bytes(40)) + ulog_message("A", b"\x00")


def main():
    os.makedirs(HERE, exist_ok=True)
    for name, data in [
        ("dataflash-minimal.bin", dataflash()),
        ("ulog-minimal.ulg", ulog()),
        (
            "dataflash-fmt-length-blanked-by-a-later-short-fmt.bin",
            dataflash_fmt_length_blanked_by_a_later_short_fmt(),
        ),
        ("ulog-parameter-key-past-its-end.ulg", ulog_parameter_key_past_its_end()),
        ("ulog-add-logged-shorter-than-its-ids.ulg", ulog_add_logged_shorter_than_its_ids()),
    ]:
        with open(os.path.join(HERE, name), "wb") as f:
            f.write(data)
        print(f"{name}: {len(data)} bytes")


if __name__ == "__main__":
    main()
