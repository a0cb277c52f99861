# The same rig against `tubeherd robot-sim` on this machine (loopback only):
#   tubeherd robot-sim examples/rigs/mona-rehearsal.yaml &
#   tubeherd live examples/rigs/mona-rehearsal.yaml --out out/live/demo
schema_version: 1
name: mona-rehearsal
scenario: demo
key_file: rig.key
link:
  kind: udp
  robots:
    - {id: 1, host: 127.0.0.1, port: 9101}
    - {id: 2, host: 127.0.0.1, port: 9102}
robots: {v_max: 0.15, w_max: 0.4, a_max: 1.0, alpha_max: 4.0}
camera: {kind: robot-sim, host: 127.0.0.1, port: 9100, max_age: 0.5}
