# A real rig: two Mona robots, each with a WiFi module at its own address, and a
# top-view camera. Check it with `tubeherd live --help`; rehearse with
# mona-rehearsal.yaml and `tubeherd robot-sim` first.
schema_version: 1
name: mona-lab
scenario: demo               # the mission: arena, receptacle, obstacles, controller settings
key_file: rig.key            # hex, at least 16 bytes: python -c "import secrets; print(secrets.token_hex(32))" > rig.key
link:
  kind: udp
  robots:
    - {id: 1, host: 192.168.4.11, port: 9101}
    - {id: 2, host: 192.168.4.12, port: 9101}
# or both robots behind one USB radio:
# link: {kind: serial, port: /dev/ttyUSB0, baudrate: 115200}
robots:                      # what the firmware enforces (firmware/core/th_config.h)
  v_max: 0.15                # m/s
  w_max: 0.4                 # rad/s
  a_max: 1.0                 # m/s^2
  alpha_max: 4.0             # rad/s^2
camera:
  kind: robot-sim            # the camera issue's detector registers a real camera here
  host: 127.0.0.1
  port: 9100
  max_age: 0.5               # s: an older frame at a tick stops both robots
live:
  lifetime: 0.3              # s: a robot stops when no valid command came for this long
  resend_interval: 0.075     # s
  handshake_timeout: 2.0     # s
  silence_timeout: 1.0       # s
  send_deadline: 0.02        # s
