"""torchstereo.render"""
