"""phenorig.drivers"""
