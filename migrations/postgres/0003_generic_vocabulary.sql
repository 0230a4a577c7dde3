-- The generic vocabulary lifemap ships (src/generic_vocabulary) is a map's vocabulary until it
-- has its own: a third `source`.
ALTER TABLE vocabularies DROP CONSTRAINT vocabularies_source_check;
ALTER TABLE vocabularies ADD CONSTRAINT vocabularies_source_check
    CHECK (source IN ('trained', 'imported', 'generic'));
