"""phenorig.analysis"""
