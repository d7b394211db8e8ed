"""torchstereo.stats"""
