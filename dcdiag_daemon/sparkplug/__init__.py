"""MQTT with the Sparkplug B payload: the daemon as an edge node (edge.py), the fleet monitor's side (fleet.py)."""
