"""phenorig.sim"""
