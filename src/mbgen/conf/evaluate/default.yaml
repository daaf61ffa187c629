resolution: 48
